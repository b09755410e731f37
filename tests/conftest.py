"""Shared fixtures: procedural textures and pairs related by a known homography."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest

from vitvs_cli import textures
from vitvs_cli.camera import D435I_COLOR


def load_script(name: str):
    """commands/<name>.py imported as a module (the scripts are not a package)."""
    path = Path(__file__).resolve().parents[1] / "commands" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def zoom_out_homography(size=(480, 640), angle_deg=10.0, zoom=0.8):
    """Rotation + zoom-out + mild perspective: every desired pixel stays inside the view."""
    h, w = size
    a = np.deg2rad(angle_deg)
    c, s = np.cos(a), np.sin(a)
    T1 = np.array([[1, 0, -w / 2], [0, 1, -h / 2], [0, 0, 1]], float)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], float)
    P = np.array([[1, 0, 0], [0, 1, 0], [1e-4, 5e-5, 1]], float)
    T2 = np.array([[1, 0, w / 2 + 6], [0, 1, h / 2 - 4], [0, 0, 1]], float)
    return T2 @ P @ R @ np.diag([zoom, zoom, 1.0]) @ T1


def make_pair(seed=0, angle_deg=10.0, zoom=0.8, size=(480, 640)):
    d = cv2.resize(textures.poster(seed), (size[1], size[0]), interpolation=cv2.INTER_AREA)
    H = zoom_out_homography(size, angle_deg, zoom)
    return d, textures.warp_homography(d, H, size), H


@pytest.fixture(scope="session")
def pair():
    return make_pair()


@pytest.fixture(scope="session")
def dense_sift():
    from vitvs_cli.features.dense_sift import DenseSiftBackbone

    return DenseSiftBackbone(308)


@pytest.fixture
def cam():
    return D435I_COLOR

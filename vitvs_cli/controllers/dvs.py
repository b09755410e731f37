"""Photometric direct visual servoing (DVS; Collewet & Marchand, IEEE T-RO 2011).

The features are the grey levels of all pixels of a downscaled, lightly blurred image; no
matching at all. This is the "DVS" baseline of the paper's Table I.

    I, I*            grey images in [0, 1] (RGB -> grey, INTER_AREA downscale, Gaussian blur)
    e = I - I*       per pixel, current minus desired, grey levels in [0, 1]
    L_I = -(Ix L_x + Iy L_y)          (N, 6), one row per pixel
        Ix = dI/dx = fx dI/du, Iy = dI/dy = fy dI/dv   gradients in NORMALIZED coordinates
        L_x, L_y: the two rows of the point interaction matrix (ibvs.interaction_matrix)
        at the pixel's normalized (x, y) and depth Z
    H = L^T L
    v = -lambda (H + mu diag(H))^-1 L^T e          Levenberg-Marquardt, twist in camera frame
    v_t = alpha v + (1 - alpha) v_{t-1}, then clamp_twist    (as in ibvs)

Which L (`DvsConfig.interaction`):
    "desired"  gradients of I* and the desired depth, built once (Collewet's usual choice,
               and the default: the most reliable on the poster scene, see DvsConfig)
    "current"  gradients of I and the current depth, rebuilt every step
    "mean"     (L(I*, Z*) + L(I, Z)) / 2, the ESM-like compromise

Pixels used in a step: inside the image minus a `border` margin (gradients and blur need
neighbours), known depth (> 0, finite; the downscaled depth is valid only where every source
pixel was), and inside the masks where masks are given (desired_mask at construction, mask
per step; a downscaled pixel counts as inside only where every source pixel was).

Units: metres, seconds (one control period), radians. Camera frame: OpenCV (x right, y down,
z forward). Pixels: (u, v) = (column, row), (0, 0) = centre of the top-left pixel.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from ..camera import Intrinsics
from ..config import INTERACTIONS, DvsConfig
from ..errors import ConfigError, ShapeError
from ..features.base import check_rgb
from ..ibvs import MIN_DEPTH_M, EmaFilter, IbvsResult, clamp_twist, interaction_matrix
from ..io import check_depth
from ..matching import Correspondences
from .base import Inputs, Observation, StepResult, unpack

__all__ = ["INTERACTIONS", "MIN_PIXELS", "DvsConfig", "PhotometricVS"]

#: Fewer used pixels than this and the step reports "not_enough_features" (zero twist).
MIN_PIXELS = 64


def scaled_size(intrinsics: Intrinsics, scale: float) -> tuple[int, int]:
    """(width, height) of the downscaled image (at least 8 x 8 pixels)."""
    return (
        max(8, int(round(intrinsics.width * scale))),
        max(8, int(round(intrinsics.height * scale))),
    )


def grey_image(rgb: np.ndarray, size: tuple[int, int], blur_sigma: float) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (h, w) float64 grey in [0, 1]; size = (w, h)."""
    g = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    if (g.shape[1], g.shape[0]) != tuple(size):
        g = cv2.resize(g, size, interpolation=cv2.INTER_AREA)
    if blur_sigma > 0:
        g = cv2.GaussianBlur(g, (0, 0), blur_sigma, borderType=cv2.BORDER_REFLECT)
    return g.astype(np.float64)


def downscale_valid(valid: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W) bool -> (h, w) bool, True only where every source pixel was True."""
    if (valid.shape[1], valid.shape[0]) == tuple(size):
        return valid.copy()
    frac = cv2.resize(valid.astype(np.float32), size, interpolation=cv2.INTER_AREA)
    return frac > 1.0 - 1e-4


def downscale_depth(depth: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) metres (0/NaN or below ibvs.MIN_DEPTH_M unknown) -> (depth (h, w), valid (h, w)
    bool)."""
    depth = np.asarray(depth, np.float64)
    ok = np.isfinite(depth) & (depth >= MIN_DEPTH_M)
    filled = np.where(ok, depth, 0.0).astype(np.float32)
    if (depth.shape[1], depth.shape[0]) != tuple(size):
        filled = cv2.resize(filled, size, interpolation=cv2.INTER_AREA)
    valid = downscale_valid(ok, size)
    return np.where(valid, filled, 0.0).astype(np.float64), valid


def normalized_gradients(grey: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference gradients of a grey image (h, w) in normalized coordinates.

    Ix = fx dI/du, Iy = fy dI/dv, with `intrinsics` the camera of THIS image size. The outer
    row and column use one-sided differences; callers drop them (DvsConfig.border).
    """
    gv, gu = np.gradient(grey)
    return gu * intrinsics.fx, gv * intrinsics.fy


def pixel_grid(intrinsics: Intrinsics) -> np.ndarray:
    """Normalized (x, y) of every pixel, (h, w, 2)."""
    x = (np.arange(intrinsics.width) - intrinsics.cx) / intrinsics.fx
    y = (np.arange(intrinsics.height) - intrinsics.cy) / intrinsics.fy
    xx, yy = np.meshgrid(x, y)
    return np.stack([xx, yy], axis=-1)


def intensity_interaction_matrix(
    Ix: np.ndarray, Iy: np.ndarray, xy: np.ndarray, Z: np.ndarray
) -> np.ndarray:
    """L_I = -(Ix L_x + Iy L_y): Ix, Iy, Z (N,), xy (N, 2) normalized -> (N, 6).

    dI/dt = L_I v at a fixed pixel for camera twist v (brightness constancy).
    """
    Ix = np.asarray(Ix, np.float64).reshape(-1)
    Iy = np.asarray(Iy, np.float64).reshape(-1)
    if Ix.shape != Iy.shape or len(Ix) != len(np.asarray(xy).reshape(-1, 2)):
        raise ShapeError(f"intensity_interaction_matrix: Ix {Ix.shape}, Iy {Iy.shape}, xy mismatch")
    Lp = interaction_matrix(xy, Z).reshape(-1, 2, 6)
    return -(Ix[:, None] * Lp[:, 0] + Iy[:, None] * Lp[:, 1])


def lm_twist(L: np.ndarray, e: np.ndarray, gain: float, mu: float) -> np.ndarray:
    """v = -gain (H + mu diag(H))^-1 L^T e with H = L^T L. L (N, 6), e (N,) -> (6,)."""
    H = L.T @ L
    A = H + mu * np.diag(np.diag(H))
    g = L.T @ e
    try:
        return -gain * np.linalg.solve(A, g)
    except np.linalg.LinAlgError:
        return -gain * (np.linalg.pinv(A) @ g)


class PhotometricVS:
    """Photometric visual servoing with a cached desired view; a Controller like ViTVS.

    desired_rgb: (H, W, 3) uint8. desired_depth: (H, W) metric Z of the desired view (0/NaN
    unknown; needed for the "desired" and "mean" interaction matrices). intrinsics: the camera
    of desired and current images. desired_mask: optional (H, W) pixels to servo on.

        vs = PhotometricVS(frame_d.rgb, frame_d.depth, scene.intrinsics)
        out = vs.step(frame.rgb, frame.depth, frame.mask)   # out.twist (6,), camera frame
        out = vs.step(Observation(frame.rgb, frame.depth, frame.mask))   # the same
    """

    inputs = Inputs(image="rgb", depth="image")

    def __init__(
        self,
        desired_rgb: np.ndarray,
        desired_depth: np.ndarray,
        intrinsics: Intrinsics,
        config: DvsConfig = DvsConfig(),  # noqa: B008 - frozen, immutable
        desired_mask: np.ndarray | None = None,
    ):
        self.config = config
        if not isinstance(self.config, DvsConfig):
            raise ConfigError(f"dvs: config must be a DvsConfig, got {type(self.config).__name__}")
        if not isinstance(intrinsics, Intrinsics):
            raise ConfigError(
                "dvs: intrinsics must be a vitvs_cli.camera.Intrinsics, "
                f"got {type(intrinsics).__name__}"
            )
        self.intrinsics = intrinsics
        self.desired_rgb, desired_depth = self._check_frame(desired_rgb, desired_depth, "desired")
        cfg = self.config
        self.size = scaled_size(intrinsics, cfg.scale)  # (w, h)
        self.small = intrinsics.scaled(*self.size)
        self._xy = pixel_grid(self.small)
        h, w = self.size[1], self.size[0]
        b = cfg.border
        if 2 * b >= min(h, w):
            raise ConfigError(f"dvs: border {b} leaves no pixels in a {w}x{h} image")
        inner = np.zeros((h, w), bool)
        inner[b:-b, b:-b] = True
        self.desired_grey = grey_image(self.desired_rgb, self.size, cfg.blur_sigma)
        self._Zd, valid_d = downscale_depth(desired_depth, self.size)
        self._base = inner
        if desired_mask is not None:
            m = np.asarray(desired_mask)
            if m.shape != intrinsics.size:
                raise ShapeError(f"desired mask: shape {m.shape}, expected {intrinsics.size}")
            self._base = self._base & downscale_valid(m > 0, self.size)
        if cfg.interaction != "current":
            self._base = self._base & valid_d
        if self._base.sum() < MIN_PIXELS:
            raise ShapeError(
                f"desired view: only {int(self._base.sum())} usable pixels (known depth, "
                f"inside the mask), need {MIN_PIXELS}"
            )
        Ix, Iy = normalized_gradients(self.desired_grey, self.small)
        self._Ld = None
        if cfg.interaction != "current":
            Zd = np.where(valid_d, self._Zd, 1.0)
            self._Ld = intensity_interaction_matrix(Ix, Iy, self._xy.reshape(-1, 2), Zd).reshape(
                h, w, 6
            )
        self._ema = EmaFilter(cfg.alpha)

    def _check_frame(self, rgb, depth, name: str) -> np.ndarray:
        rgb = check_rgb(rgb, f"{name} image")
        if rgb.shape[:2] != self.intrinsics.size:
            raise ShapeError(
                f"{name} image is {rgb.shape[1]}x{rgb.shape[0]}, intrinsics say "
                f"{self.intrinsics.width}x{self.intrinsics.height}"
            )
        if depth is None:
            raise ShapeError(f"{name} view: needs its depth image")
        return rgb, check_depth(depth, rgb.shape[:2], f"{name} depth")

    def describe_config(self) -> dict:
        """The resolved configuration (JSON-able)."""
        return {
            "controller": {"method": "dvs", **self.config.to_dict()},
            "features": {
                "kind": "photometric",
                "width": self.size[0],
                "height": self.size[1],
                "intrinsics": self.small.to_dict(),
                "desired_pixels": int(self._base.sum()),
            },
        }

    def reset(self, seed: int | None = None) -> None:
        """Clear the velocity filter (`seed` is accepted for symmetry with ViTVS: DVS draws
        nothing at random)."""
        self._ema.reset()

    def step(
        self,
        observation: Observation | np.ndarray,
        depth: np.ndarray | None = None,
        mask: np.ndarray | None = None,
    ) -> StepResult:
        """One photometric VS step. depth: (H, W) metric Z of `rgb` (0/NaN = unknown; used
        by the "current"/"mean" interaction matrices only). mask: optional (H, W) pixels of
        the current view to use (e.g. the poster mask); others are dropped.

        The result's ibvs.error is e = I - I* (grey levels in [0, 1]) of the used pixels of the
        downscaled image, row-major; ibvs.used is the (h, w) bool mask of those pixels.
        """
        rgb, depth, mask = unpack(observation, depth, mask)
        t0 = time.perf_counter()
        cfg = self.config
        rgb, depth = self._check_frame(rgb, depth, "current")
        used = self._base.copy()
        if mask is not None:
            m = np.asarray(mask)
            if m.shape != rgb.shape[:2]:
                raise ShapeError(f"current mask: shape {m.shape} does not match the image")
            used &= downscale_valid(m > 0, self.size)
        grey = grey_image(rgb, self.size, cfg.blur_sigma)
        L_cur = None
        if cfg.interaction != "desired":
            Z, valid = downscale_depth(depth, self.size)
            used &= valid
            Ix, Iy = normalized_gradients(grey, self.small)
            L_cur = intensity_interaction_matrix(Ix[used], Iy[used], self._xy[used], Z[used])
        t1 = time.perf_counter()
        e = grey[used] - self.desired_grey[used]
        if e.size < MIN_PIXELS:
            zero = np.zeros(6)
            res = IbvsResult(False, zero, zero.copy(), e, used, "not_enough_features")
            return StepResult(
                zero, False, res.status, Correspondences.empty(), res, self._timings(t0, t1)
            )
        if cfg.interaction == "desired":
            L = self._Ld[used]
        elif cfg.interaction == "current":
            L = L_cur
        else:
            L = 0.5 * (self._Ld[used] + L_cur)
        raw = lm_twist(L, e, cfg.gain, cfg.mu)
        twist = clamp_twist(self._ema(raw), cfg.max_velocity)
        res = IbvsResult(True, twist, raw, e, used)
        return StepResult(twist, True, "ok", Correspondences.empty(), res, self._timings(t0, t1))

    @staticmethod
    def _timings(t0: float, t1: float) -> dict:
        return {"features": t1 - t0, "matching": 0.0, "control": time.perf_counter() - t1}

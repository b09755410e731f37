"""The classical sparse baselines of the paper: SIFT, ORB and AKAZE with OpenCV.

Keypoints and descriptors in both images, brute-force nearest neighbours (L2 for SIFT, Hamming
for the binary ORB and AKAZE descriptors) with cross-checking, ranked by descriptor distance and
the best `num_pairs` kept. Returns the same Correspondences as the dense matcher, where
`similarity` is 1 - distance / max_distance of the descriptor type (higher is better).
"""

from __future__ import annotations

import cv2
import numpy as np

from ..errors import ConfigError
from ..matching import Correspondences
from . import SPARSE_METHODS

METHODS = SPARSE_METHODS


def _mask_u8(mask: np.ndarray | None) -> np.ndarray | None:
    return None if mask is None else (np.asarray(mask) > 0).astype(np.uint8) * 255


class SparseMatcher:
    """Detector + descriptor + brute-force matcher of one OpenCV method."""

    def __init__(self, method: str = "orb", num_pairs: int = 24, max_features: int | None = None):
        """max_features: detector budget; None keeps OpenCV's defaults (SIFT: all, ORB: 500)."""
        if method not in METHODS:
            raise ConfigError(f"unknown sparse method {method!r}; expected one of {METHODS}")
        self.method = method
        self.num_pairs = int(num_pairs)
        if method == "sift":
            self._det = cv2.SIFT_create(nfeatures=max_features or 0)
            self._norm, self._max = cv2.NORM_L2, 512.0 * np.sqrt(2.0)
        elif method == "orb":
            self._det = cv2.ORB_create(nfeatures=max_features or 500)
            self._norm, self._max = cv2.NORM_HAMMING, 256.0
        else:
            self._det = cv2.AKAZE_create()
            self._norm, self._max = cv2.NORM_HAMMING, 486.0
        self._bf = cv2.BFMatcher(self._norm, crossCheck=True)

    def detect(self, image: np.ndarray, mask: np.ndarray | None = None):
        """(keypoints (M, 2) float64 (u, v), descriptors (M, D) or None) of an (H, W, 3) RGB
        or (H, W) grey uint8 image (the detectors work in grey)."""
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        kps, desc = self._det.detectAndCompute(gray, _mask_u8(mask))
        pts = np.array([k.pt for k in kps], np.float64).reshape(-1, 2)
        return pts, desc

    def match_features(self, desired, current) -> Correspondences:
        (pd, dd), (pc, dc) = desired, current
        if dd is None or dc is None or len(pd) == 0 or len(pc) == 0:
            return Correspondences.empty()
        matches = sorted(self._bf.match(dd, dc), key=lambda m: m.distance)
        n_cand = len(matches)
        matches = matches[: self.num_pairs]
        if not matches:
            return Correspondences.empty()
        qi = np.array([m.queryIdx for m in matches])
        ti = np.array([m.trainIdx for m in matches])
        sim = 1.0 - np.array([m.distance for m in matches], np.float64) / self._max
        return Correspondences(pd[qi], pc[ti], sim, n_cand)

    def match(self, desired_rgb, current_rgb, desired_mask=None, current_mask=None):
        return self.match_features(
            self.detect(desired_rgb, desired_mask), self.detect(current_rgb, current_mask)
        )

    def config(self) -> dict:
        return {"backbone": self.method, "num_pairs": self.num_pairs}

"""Initial rotation compensation: which in-plane rotation of the current image fits best?

The current image is rotated by each candidate angle (default 0, 90, 180, -90 degrees; any N
equally spaced angles on request), all rotations go through the backbone in one batch, each is
matched against the desired view, and the angle whose selected pairs have the highest mean
similarity wins.

Sign convention: `angle_deg` is the counter-clockwise rotation (as displayed, v pointing down)
to apply to the current image so that it looks like the desired one. Rotating the camera by
+angle_deg about its optical axis (+z of the OpenCV camera frame) has the same effect on the
image, so a robot compensates by that roll.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .errors import ConfigError
from .features import DenseExtractor
from .features.base import Descriptors
from .matching import Correspondences, MatchConfig, match_descriptors


@dataclass(frozen=True)
class RotationResult:
    """angle_deg: best angle; scores: {angle_deg: mean similarity}; matches: {angle: pairs}."""

    angle_deg: float
    scores: dict[float, float]
    matches: dict[float, Correspondences]

    def to_dict(self) -> dict:
        return {
            "angle_deg": self.angle_deg,
            "scores": {f"{a:g}": s for a, s in self.scores.items()},
            "pairs": {f"{a:g}": len(m) for a, m in self.matches.items()},
        }


def candidate_angles(n: int = 4) -> list[float]:
    """N equally spaced angles in (-180, 180], starting at 0: 4 -> [0, 90, 180, -90]."""
    if not isinstance(n, int) or n < 1:
        raise ConfigError(f"number of rotation angles must be a positive integer, got {n!r}")
    out = []
    for i in range(n):
        a = 360.0 * i / n
        out.append(a - 360.0 if a > 180.0 else a)
    return out


def rotate_image(image: np.ndarray, angle_deg: float, border: int = 0) -> np.ndarray:
    """Rotate counter-clockwise (as displayed) about the image centre.

    Multiples of 90 degrees are exact (np.rot90; width and height swap for 90 and -90);
    other angles keep the size and fill the corners with `border`. Colour and grey images are
    interpolated bilinearly, bool masks by nearest neighbour.
    """
    q = angle_deg / 90.0
    if abs(q - round(q)) < 1e-9:
        return np.ascontiguousarray(np.rot90(image, k=int(round(q)) % 4))
    h, w = image.shape[:2]
    M = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), angle_deg, 1.0)
    interp = cv2.INTER_NEAREST if image.dtype == bool else cv2.INTER_LINEAR  # masks: nearest
    src = image.astype(np.uint8) if image.dtype == bool else image
    out = cv2.warpAffine(src, M, (w, h), flags=interp, borderValue=border)
    return out.astype(bool) if image.dtype == bool else out


def compensate_rotation(
    extractor: DenseExtractor,
    desired: Descriptors,
    current_rgb: np.ndarray,
    angles: list[float] | None = None,
    config: MatchConfig = MatchConfig(),
    seed: int = 0,
    desired_mask: np.ndarray | None = None,
    current_mask: np.ndarray | None = None,
) -> RotationResult:
    """Score each candidate rotation of the current image against the desired descriptors.

    Every angle uses a generator seeded with `seed`, so the comparison is fair and repeatable.
    """
    angles = candidate_angles(4) if angles is None else list(angles)
    rotated = [rotate_image(current_rgb, a, border=128) for a in angles]
    masks = [None if current_mask is None else rotate_image(current_mask > 0, a) for a in angles]
    # Rotations by 90 degrees swap width and height; all are resized to the S x S input anyway,
    # so resize here and describe every rotation in one batch.
    size = extractor.backbone.input_size
    square = [cv2.resize(im, (size, size), interpolation=cv2.INTER_AREA) for im in rotated]
    batch = extractor.describe(square)
    descs = [_with_size(batch[i], im.shape[:2]) for i, im in enumerate(rotated)]
    scores, matches = {}, {}
    for i, a in enumerate(angles):
        m = match_descriptors(
            desired, descs[i], config, np.random.default_rng(seed), desired_mask, masks[i]
        )
        scores[a], matches[a] = m.mean_similarity, m
    best = max(angles, key=lambda a: scores[a])
    return RotationResult(float(best), scores, matches)


def _with_size(d: Descriptors, size: tuple[int, int]) -> Descriptors:
    return Descriptors(d.desc, (int(size[0]), int(size[1])), d.input_size, d.patch_size, d.stride)

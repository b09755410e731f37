"""Pinhole intrinsics and pixel <-> normalized image coordinates.

Pixels are (u, v) = (column, row), float, with (0, 0) at the centre of the top-left pixel.
Normalized coordinates are x = (u - cx) / fx, y = (v - cy) / fy in the OpenCV camera frame
(x right, y down, z forward).
"""

from __future__ import annotations

import inspect
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .errors import ConfigError, InputFileError, VitvsWarning, unknown_names
from .io import read_json

_KEYS = ("fx", "fy", "cx", "cy", "width", "height")

#: Focal lengths (pixels) taken: beyond them the normalized coordinates over- or underflow
#: the interaction matrix (1e-160 px: its SVD fails; 1e308 px: every error rounds to 0).
FOCAL_RANGE_PX = (1e-3, 1e8)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera without distortion. Units: pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __new__(cls, *args, **kwargs):
        # Intrinsics(K) with a camera matrix: say where a matrix goes, not the generated
        # __init__'s "missing 5 required positional arguments"
        first = args[0] if args else kwargs.get("fx")
        if isinstance(first, np.ndarray | list | tuple) and np.ndim(first) >= 1:
            raise ConfigError(
                "intrinsics: fx must be a number; for a camera matrix use "
                "Intrinsics.from_matrix(K, width, height)"
            )
        return super().__new__(cls)

    def __post_init__(self) -> None:
        vals = (self.fx, self.fy, self.cx, self.cy)
        for k, v in zip(("fx", "fy", "cx", "cy"), vals, strict=True):
            if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
                raise ConfigError(f"intrinsics: {k} must be a number, got {v!r}")
        for k in ("width", "height"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int | np.integer):
                raise ConfigError(f"intrinsics: {k} must be a whole number of pixels, got {v!r}")
        if not all(np.isfinite(v) for v in vals):
            raise ConfigError(f"intrinsics: fx, fy, cx, cy must be finite, got {vals}")
        if not (self.fx > 0 and self.fy > 0):
            raise ConfigError(f"intrinsics: fx and fy must be > 0, got fx={self.fx}, fy={self.fy}")
        lo, hi = FOCAL_RANGE_PX
        if not (lo <= self.fx <= hi and lo <= self.fy <= hi):
            raise ConfigError(
                f"intrinsics: fx and fy must be in {lo:g}..{hi:g} px (a focal length in pixels), "
                f"got fx={self.fx:g}, fy={self.fy:g}"
            )
        if not (self.width > 0 and self.height > 0):
            raise ConfigError(
                f"intrinsics: width and height must be > 0, got {self.width}x{self.height}"
            )

    def principal_point_note(self) -> str | None:
        """What is odd about the principal point, or None: outside the image means intrinsics
        of another resolution, or cx, cy swapped (the files that give intrinsics warn)."""
        if -0.5 <= self.cx <= self.width - 0.5 and -0.5 <= self.cy <= self.height - 0.5:
            return None
        return (
            f"the principal point ({self.cx:g}, {self.cy:g}) lies outside the "
            f"{self.width}x{self.height} image (cx, cy in pixels of this resolution?)"
        )

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name of the camera matrix
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def size(self) -> tuple[int, int]:
        """(height, width) of images taken with this camera."""
        return (self.height, self.width)

    def normalize(self, px: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) as (u, v) -> normalized coordinates (N, 2) as (x, y)."""
        px = np.asarray(px, dtype=np.float64).reshape(-1, 2)
        return np.stack([(px[:, 0] - self.cx) / self.fx, (px[:, 1] - self.cy) / self.fy], axis=1)

    def denormalize(self, xy: np.ndarray) -> np.ndarray:
        """Normalized coordinates (N, 2) -> pixels (N, 2) as (u, v)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return np.stack([xy[:, 0] * self.fx + self.cx, xy[:, 1] * self.fy + self.cy], axis=1)

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Points (N, 3) in the camera frame -> pixels (N, 2). Points need z > 0."""
        p_cam = np.asarray(p_cam, dtype=np.float64).reshape(-1, 3)
        return self.denormalize(p_cam[:, :2] / p_cam[:, 2:3])

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict, source: str = "intrinsics") -> Intrinsics:
        if not isinstance(d, dict):
            raise ConfigError(f"{source}: expected an object with keys {', '.join(_KEYS)}")
        missing = [k for k in _KEYS if k not in d]
        unknown = sorted(set(d) - set(_KEYS))
        if missing:
            raise ConfigError(f"{source}: missing key(s) {', '.join(missing)}")
        if unknown:
            raise ConfigError(f"{source}: {unknown_names('key', unknown, _KEYS)}")
        for k in _KEYS:  # "300" is text, not a number: float() would take it
            if isinstance(d[k], bool) or not isinstance(d[k], int | float):
                raise ConfigError(f"{source}: {k} must be a number, got {d[k]!r}")
        try:
            for k in ("width", "height"):
                v = d[k]  # inf and NaN: no int; an int past float's range: OverflowError
                if (isinstance(v, float) and not np.isfinite(v)) or float(v) != int(v):
                    raise ValueError(f"{k} must be a whole number of pixels, got {d[k]!r}")
            return cls(
                fx=float(d["fx"]),
                fy=float(d["fy"]),
                cx=float(d["cx"]),
                cy=float(d["cy"]),
                width=int(d["width"]),
                height=int(d["height"]),
            )
        except (TypeError, ValueError, OverflowError) as e:
            raise ConfigError(f"{source}: values must be numbers ({e})") from None

    @classmethod
    def from_matrix(cls, K: np.ndarray, width: int, height: int) -> Intrinsics:  # noqa: N803
        """From a 3x3 camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (e.g. OpenCV's
        calibrateCamera) and the image size it belongs to; skew is refused."""
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ConfigError(f"intrinsics: a camera matrix is 3x3, got shape {K.shape}")
        if K[0, 1] != 0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            raise ConfigError(
                "intrinsics: the camera matrix must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] "
                f"(no skew), got {K.tolist()}"
            )
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), width, height)

    @classmethod
    def from_json(cls, path: str | Path) -> Intrinsics:
        """Read {"fx", "fy", "cx", "cy", "width", "height"} from a JSON file."""
        path = Path(path)
        d = read_json(path, "an intrinsics file")
        try:
            K = cls.from_dict(d, source=str(path))
        except ConfigError as e:
            raise InputFileError(path, str(e).removeprefix(f"{path}: ")) from None
        if (note := K.principal_point_note()) is not None:
            warnings.warn(f"{path}: {note}", VitvsWarning, stacklevel=2)
        return K

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera at another image resolution (pixel-centre convention kept)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
            width=width,
            height=height,
        )


# the generated __init__'s signature for help() and editors (__new__ above takes *args)
Intrinsics.__signature__ = inspect.Signature(
    list(inspect.signature(Intrinsics.__init__).parameters.values())[1:]
)


#: Intel RealSense D435i colour camera at 640x480 as simulated in the paper (65 deg horizontal FOV).
D435I_COLOR = Intrinsics(fx=502.3016, fy=502.3016, cx=320.0, cy=240.0, width=640, height=480)

PRESETS = {"d435i": D435I_COLOR}

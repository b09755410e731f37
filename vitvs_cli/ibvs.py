"""Classical image-based visual servoing with point features (Chaumette & Hutchinson 2006).

    e = s - s*                      s: current normalized points (x, y), s*: desired ones
    L_i = [[-1/Z, 0, x/Z, x*y, -(1 + x^2), y],
           [0, -1/Z, y/Z, 1 + y^2, -x*y, -x]]   built from the CURRENT x, y and depth Z
    v = -lambda * pinv(L) e          camera twist (vx, vy, vz, wx, wy, wz), camera frame
    v_t = alpha * v + (1 - alpha) * v_{t-1}    exponential moving average (v_{-1} = 0, or, with
                                               start="first", v_0 = the first twist itself)
    clamp: if any |v_i| exceeds max_velocity, the whole twist is scaled down (direction kept)

Options of the authors' benchmark code (IbvsConfig; off by default): round_pixels rounds both
pixel sets to integers (half to even, as np.round) before the error and the depth lookup;
unknown_depth_m replaces an unknown depth (0, NaN, outside the image) by that value (the
authors: 100 m) instead of dropping the point.

Units: metres, seconds (one control period), radians. Camera frame: OpenCV (x right, y down,
z forward).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import Intrinsics
from .config import is_finite_number
from .errors import ConfigError, ShapeError

MIN_POINTS = 3
#: depths below this (metres) are unknown, as 0 is: a point a micrometre from the camera is no
#: measurement, and the interaction matrix of 1e-310 m overflows (the pseudo-inverse fails)
MIN_DEPTH_M = 1e-6


@dataclass(frozen=True)
class IbvsConfig:
    """gain: lambda; alpha: EMA weight of the new velocity; max_velocity: clamp (m/s, rad/s).

    round_pixels: round desired and current pixels to integers first (the authors' code).
    unknown_depth_m: depth used where it is unknown (the authors: 100.0); None drops the point.
    """

    gain: float = 0.03
    alpha: float = 0.8
    max_velocity: float = 1.0
    round_pixels: bool = False
    unknown_depth_m: float | None = None

    def __post_init__(self) -> None:
        if not (is_finite_number(self.gain) and self.gain > 0):
            raise ConfigError(f"gain (lambda) must be a finite number > 0, got {self.gain!r}")
        if not (is_finite_number(self.alpha) and 0.0 < self.alpha <= 1.0):
            raise ConfigError(f"alpha must be in (0, 1], got {self.alpha!r}")
        if not (is_finite_number(self.max_velocity) and self.max_velocity > 0):
            raise ConfigError(
                f"max_velocity must be a finite number > 0, got {self.max_velocity!r}"
            )
        if not isinstance(self.round_pixels, bool):  # "false" is a true value
            raise ConfigError(f"round_pixels must be true or false, got {self.round_pixels!r}")
        if self.unknown_depth_m is not None and not (
            is_finite_number(self.unknown_depth_m) and self.unknown_depth_m > 0
        ):
            raise ConfigError(f"unknown_depth_m must be > 0 or None, got {self.unknown_depth_m!r}")


@dataclass(frozen=True)
class IbvsResult:
    """One control step.

    ok: False when fewer than 3 points had a known depth ("not enough features"); the twist is
        then zero and the filter is left untouched.
    twist: (6,) filtered, clamped camera twist. raw_twist: (6,) -lambda pinv(L) e before both.
    error: (2N,) e = s - s* of the used points, normalized units. used: (M,) bool per input point.
    """

    ok: bool
    twist: np.ndarray
    raw_twist: np.ndarray
    error: np.ndarray
    used: np.ndarray
    status: str = "ok"

    @property
    def error_norm(self) -> float:
        return float(np.linalg.norm(self.error)) if self.error.size else float("nan")

    @property
    def n_used(self) -> int:
        return int(self.used.sum())


def interaction_matrix(xy: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Stacked point interaction matrices: xy (N, 2) normalized, Z (N,) metres -> (2N, 6)."""
    xy = np.asarray(xy, dtype=np.float64)
    Z = np.asarray(Z, dtype=np.float64).reshape(-1)
    if xy.ndim != 2 or xy.shape[1] != 2 or len(Z) != len(xy):
        raise ShapeError(f"interaction_matrix: xy {xy.shape} and Z {Z.shape} must be (N, 2), (N,)")
    x, y = xy[:, 0], xy[:, 1]
    iz = 1.0 / Z
    L = np.empty((len(x), 2, 6))  # filled column by column: a quarter of the time of np.stack
    Lx, Ly = L[:, 0], L[:, 1]
    Lx[:, 0], Lx[:, 1], Lx[:, 2] = -iz, 0.0, x * iz
    Lx[:, 3], Lx[:, 4], Lx[:, 5] = x * y, -(1 + x * x), y
    Ly[:, 0], Ly[:, 1], Ly[:, 2] = 0.0, -iz, y * iz
    Ly[:, 3], Ly[:, 4], Ly[:, 5] = 1 + y * y, -x * y, -x
    return L.reshape(-1, 6)


def control_law(current_xy: np.ndarray, desired_xy: np.ndarray, Z: np.ndarray, gain: float):
    """v = -gain * pinv(L(current_xy, Z)) (s - s*). Returns (twist (6,), error (2N,))."""
    e = (np.asarray(current_xy, np.float64) - np.asarray(desired_xy, np.float64)).reshape(-1)
    L = interaction_matrix(current_xy, Z)
    return -gain * (np.linalg.pinv(L) @ e), e


def clamp_twist(v: np.ndarray, max_velocity: float) -> np.ndarray:
    """Scale the twist so no component exceeds max_velocity in magnitude (direction kept)."""
    m = float(np.max(np.abs(v))) if v.size else 0.0
    return v * (max_velocity / m) if m > max_velocity else v


def sample_depth(depth, px: np.ndarray) -> np.ndarray:
    """Depth (H, W) metres at pixels (N, 2) (u, v), nearest pixel; outside the image -> NaN.

    `depth` may also be a function px (N, 2) -> Z (N,) (analytic depth of a simulator)."""
    px = np.asarray(px, np.float64).reshape(-1, 2)
    if callable(depth):
        return _depth_from_function(depth, px)
    h, w = depth.shape
    u = np.rint(px[:, 0]).astype(np.int64)
    v = np.rint(px[:, 1]).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    Z = np.full(len(px), np.nan)
    Z[inside] = depth[v[inside], u[inside]]
    return Z


def _depth_from_function(depth, px: np.ndarray) -> np.ndarray:
    """Z (N,) from a depth function, with the checks a depth array gets (io.check_depth):
    float metres (integers are refused: millimetres?), within float32, a warning for an
    implausible median; negatives are left to the control law, which takes them as unknown."""
    from .io import depth_problem, warn_implausible_depth

    got = depth(px)
    n = len(px)
    arr = np.asarray(got) if got is not None else None
    if arr is None or arr.dtype == object:
        raise ShapeError(
            f"depth function returned {type(got).__name__}; expected ({n},) float metres"
        )
    if np.iscomplexobj(arr):
        raise ShapeError("depth function returned complex values; expected metres")
    if arr.shape not in ((n,), (n, 1)):
        raise ShapeError(
            f"depth function returned shape {arr.shape} for {n} pixels; expected ({n},)"
        )
    if np.issubdtype(arr.dtype, np.integer) or arr.dtype == bool:
        raise ShapeError(
            f"depth function returned integers ({arr.dtype}): not metres (millimetres?); "
            "return float metres"
        )
    if not np.issubdtype(arr.dtype, np.floating):
        raise ShapeError(f"depth function returned {arr.dtype} values that are not numbers")
    Z = arr.astype(np.float64).reshape(-1)
    # a negative Z is behind the camera (an analytic depth's ray that misses): unknown
    problem = depth_problem(np.abs(Z))
    if problem is not None:
        raise ShapeError(f"depth function: {problem}")
    warn_implausible_depth(Z, "depth function", stacklevel=6)
    return Z


EMA_STARTS = ("zero", "first")


class EmaFilter:
    """v_t = alpha * v_new + (1 - alpha) * v_{t-1}, starting from v_{-1} = 0 (start="zero"), or
    from the first twist itself, v_0 = v_new (start="first": the authors' update_ema)."""

    def __init__(self, alpha: float = 0.8, start: str = "zero"):
        if start not in EMA_STARTS:
            raise ConfigError(f"EMA start must be one of {', '.join(EMA_STARTS)}, got {start!r}")
        self.alpha = float(alpha)
        self.start = start
        self.reset()

    def __call__(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, np.float64)
        if self._empty:
            self._empty = False
            if self.start == "first":
                self.state = v.copy()
                return self.state.copy()
        self.state = self.alpha * v + (1.0 - self.alpha) * self.state
        return self.state.copy()

    def reset(self) -> None:
        self.state = np.zeros(6)
        self._empty = True


def ibvs_step(
    desired_px: np.ndarray,
    current_px: np.ndarray,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    config: IbvsConfig,
    ema: EmaFilter | None = None,
) -> IbvsResult:
    """One IBVS step from matched pixels and the current depth image.

    desired_px, current_px: (N, 2) (u, v) in the desired and current image (same camera).
    depth: (H, W) metric Z of the current image, or a function px (N, 2) -> Z (N,); 0, NaN or
    anything below MIN_DEPTH_M (a function's negative values too) = unknown: such points are
    dropped (or get config.unknown_depth_m).
    """
    desired_px = np.asarray(desired_px, np.float64).reshape(-1, 2)
    current_px = np.asarray(current_px, np.float64).reshape(-1, 2)
    if desired_px.shape != current_px.shape:
        raise ShapeError(f"ibvs: desired {desired_px.shape} vs current {current_px.shape}")
    if not callable(depth) and depth.shape != intrinsics.size:
        raise ShapeError(f"ibvs: depth {depth.shape} does not match intrinsics {intrinsics.size}")
    if config.round_pixels:
        desired_px, current_px = np.round(desired_px), np.round(current_px)
    Z = sample_depth(depth, current_px)
    known = np.isfinite(Z) & (Z >= MIN_DEPTH_M)  # below it: 0, or no depth a camera measures
    if config.unknown_depth_m is not None:
        Z = np.where(known, Z, config.unknown_depth_m)
        known = np.ones_like(known)
    used = known
    if used.sum() < MIN_POINTS:
        zero = np.zeros(6)
        # enough pairs, but too few with a known depth (0 / NaN there): say so
        why = "unknown_depth" if len(Z) >= MIN_POINTS else "not_enough_features"
        return IbvsResult(False, zero, zero.copy(), np.zeros(0), used, why)
    raw, e = control_law(
        intrinsics.normalize(current_px[used]),
        intrinsics.normalize(desired_px[used]),
        Z[used],
        config.gain,
    )
    v = ema(raw) if ema is not None else raw
    return IbvsResult(True, clamp_twist(v, config.max_velocity), raw, e, used)

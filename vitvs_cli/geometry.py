"""SE(3) helpers: exponential and logarithm maps, pose error, interpolation.

Conventions (see DESIGN.md):
    T_a_b   4x4 homogeneous pose that maps points in frame b to frame a: p_a = T_a_b @ p_b.
    twist   (6,) = (vx, vy, vz, wx, wy, wz): linear velocity first, then angular velocity,
            both expressed in the body (camera) frame, m/s and rad/s (or m and rad once
            multiplied by a time step).

Rotations go through scipy's `Rotation`; the translation part of the exponential map uses the
closed-form left Jacobian V(w) with Taylor series near w = 0, so small angles are exact to
machine precision rather than dividing 0 by 0.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import ShapeError

# Below this rotation angle (rad) the coefficients of V and V^-1 use their Taylor series
# (truncation error < 1e-23 there); above it the closed forms lose no more than ~1e-12.
_SMALL_ANGLE = 1e-2


def _check(x: np.ndarray | list | tuple, shape: tuple[int, ...], name: str) -> np.ndarray:
    """`x` as a float64 array of exactly `shape`; ShapeError naming the bad shape otherwise."""
    a = np.asarray(x, dtype=np.float64)
    if a.shape != shape:
        raise ShapeError(f"{name}: expected shape {shape}, got {a.shape}")
    return a


def _check_T(T: np.ndarray, name: str = "T", batch: bool = False) -> np.ndarray:  # noqa: N802
    """A (4, 4) pose, or with `batch` a (4, 4) or (N, 4, 4) stack of poses."""
    a = np.asarray(T, dtype=np.float64)
    ok = a.shape == (4, 4) or (batch and a.ndim == 3 and a.shape[1:] == (4, 4))
    if not ok:
        expected = "(4, 4) or (N, 4, 4)" if batch else "(4, 4)"
        raise ShapeError(f"{name}: expected a pose of shape {expected}, got {a.shape}")
    return a


def _hat(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix [w]x (3, 3) with [w]x @ p = w x p."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:  # noqa: N802 - T is the usual name
    """Pose (4, 4) from a rotation matrix R (3, 3) and a translation t (3,)."""
    R = _check(R, (3, 3), "make_T: R")
    t = _check(t, (3,), "make_T: t")
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def roll(angle_deg: float) -> np.ndarray:
    """4x4 rotation about +z (a camera's optical axis) by angle_deg: T @ roll(a) rolls a
    camera T by a, counter-clockwise as its image shows it."""
    a = np.deg2rad(angle_deg)
    c, s = np.cos(a), np.sin(a)
    return make_T(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.zeros(3))


def wrap_deg(angle_deg: float) -> float:
    """An angle in degrees wrapped to [-180, 180)."""
    return (float(angle_deg) + 180.0) % 360.0 - 180.0


def closest_roll_deg(T_world_cam: np.ndarray, T_world_goal: np.ndarray) -> float:  # noqa: N803
    """The roll a about the camera's optical axis (T_world_cam @ roll(a)) that leaves the
    smallest rotation to the goal: the twist about z of R = R_world_cam^T R_world_goal. For a
    camera rolled away from the goal by b (T_world_goal @ roll(-b)) it is b."""
    R = _check_T(T_world_cam, "closest_roll_deg: T_world_cam")[:3, :3].T
    R = R @ _check_T(T_world_goal, "closest_roll_deg: T_world_goal")[:3, :3]
    return float(np.degrees(np.arctan2(R[1, 0] - R[0, 1], R[0, 0] + R[1, 1])))


def invert(T: np.ndarray) -> np.ndarray:
    """T_b_a from T_a_b (4, 4), using R^T rather than a general matrix inverse."""
    T = _check_T(T, "invert: T")
    R, t = T[:3, :3], T[:3, 3]
    return make_T(R.T, -R.T @ t)


def se3_exp(twist: np.ndarray) -> np.ndarray:
    """Exact exponential map: twist (6,) = (v, w) -> pose (4, 4).

    R = exp([w]x) and t = V(w) v with V = I + (1 - cos a)/a^2 [w]x + (a - sin a)/a^3 [w]x^2,
    a = |w|. A constant body twist applied for unit time moves the frame by this pose.
    """
    xi = _check(twist, (6,), "se3_exp: twist")
    v, w = xi[:3], xi[3:]
    a = float(np.linalg.norm(w))
    W = _hat(w)
    if a < _SMALL_ANGLE:
        a2 = a * a
        s = 1.0 - a2 / 6.0 + a2**2 / 120.0 - a2**3 / 5040.0  # sin a / a
        b = 0.5 - a2 / 24.0 + a2**2 / 720.0 - a2**3 / 40320.0  # (1 - cos a) / a^2
        c = 1.0 / 6.0 - a2 / 120.0 + a2**2 / 5040.0 - a2**3 / 362880.0  # (a - sin a) / a^3
    else:
        s = np.sin(a) / a
        b = 2.0 * np.sin(0.5 * a) ** 2 / a**2  # (1 - cos a) / a^2 without cancellation
        c = (a - np.sin(a)) / a**3
    W2 = W @ W
    R = np.eye(3) + s * W + b * W2  # Rodrigues
    V = np.eye(3) + b * W + c * W2
    return make_T(R, V @ v)


def se3_log(T: np.ndarray) -> np.ndarray:
    """Logarithm map: pose (4, 4) -> twist (6,) = (v, w) with se3_exp(se3_log(T)) == T.

    The rotation vector w has angle in [0, pi]; at exactly pi its sign is scipy's choice.
    """
    T = _check_T(T, "se3_log: T")
    w = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    a = float(np.linalg.norm(w))
    W = _hat(w)
    if a < _SMALL_ANGLE:
        a2 = a * a
        d = 1.0 / 12.0 + a2 / 720.0 + a2**2 / 30240.0 + a2**3 / 1209600.0
    else:
        # (1 - a sin a / (2 (1 - cos a))) / a^2, written without the 1 - cos a cancellation
        d = (1.0 - 0.5 * a / np.tan(0.5 * a)) / a**2
    V_inv = np.eye(3) - 0.5 * W + d * (W @ W)
    return np.concatenate([V_inv @ T[:3, 3], w])


def rotation_angle(R: np.ndarray) -> np.ndarray | float:
    """Angle (rad, in [0, pi]) of rotation matrices (3, 3) or (N, 3, 3)."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3) or R.ndim not in (2, 3):
        raise ShapeError(f"rotation_angle: expected (3, 3) or (N, 3, 3), got {R.shape}")
    ang = Rotation.from_matrix(R).magnitude()
    return float(ang) if R.ndim == 2 else np.asarray(ang)


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple:
    """(translation_m, rotation_rad) between two poses of the same frame in the same world.

    translation = |t_a - t_b| (distance between the frame origins), rotation = angle of
    R_a^T R_b. Accepts (4, 4) pairs (floats out) or (N, 4, 4) stacks, broadcasting a single
    pose against a stack (arrays (N,) out).
    """
    A = _check_T(T_a, "pose_error: T_a", batch=True)
    B = _check_T(T_b, "pose_error: T_b", batch=True)
    if A.ndim == 3 and B.ndim == 3 and A.shape[0] != B.shape[0]:
        raise ShapeError(f"pose_error: stacks of different lengths {A.shape} and {B.shape}")
    trans = np.linalg.norm(A[..., :3, 3] - B[..., :3, 3], axis=-1)
    rel = np.swapaxes(A[..., :3, :3], -1, -2) @ B[..., :3, :3]
    rot = rotation_angle(rel)
    if A.ndim == 2 and B.ndim == 2:
        return float(trans), float(rot)
    return np.asarray(trans), np.asarray(rot)


def interpolate(T0: np.ndarray, T1: np.ndarray, t: float | np.ndarray) -> np.ndarray:
    """Poses between T0 (t = 0) and T1 (t = 1): linear in position, slerp in rotation.

    Position p(t) = (1 - t) p0 + t p1; rotation R(t) = R0 exp(t log(R0^T R1)), the shortest
    rotation at constant angular rate. The two are independent (not a screw motion). `t` a
    float gives (4, 4); a 1-D array gives (N, 4, 4); t outside [0, 1] extrapolates.
    """
    T0 = _check_T(T0, "interpolate: T0")
    T1 = _check_T(T1, "interpolate: T1")
    ts = np.asarray(t, dtype=np.float64)
    if ts.ndim > 1:
        raise ShapeError(f"interpolate: t must be a number or a 1-D array, got shape {ts.shape}")
    tt = np.atleast_1d(ts)
    R0 = T0[:3, :3]
    rel = Rotation.from_matrix(R0.T @ T1[:3, :3]).as_rotvec()
    out = np.tile(np.eye(4), (len(tt), 1, 1))
    out[:, :3, :3] = R0 @ Rotation.from_rotvec(tt[:, None] * rel).as_matrix()
    out[:, :3, 3] = (1.0 - tt)[:, None] * T0[:3, 3] + tt[:, None] * T1[:3, 3]
    return out[0] if ts.ndim == 0 else out


def adjoint(T_a_b: np.ndarray) -> np.ndarray:  # noqa: N803
    """(6, 6) map of body twists (v, w) in frame b to the same motion as a twist in frame a:
    [[R, [p]x R], [0, R]] with R, p of T_a_b. For an eye-in-hand camera,
    `adjoint(T_hand_cam) @ twist` is the controller's camera twist in the hand frame."""
    T = _check_T(T_a_b, "adjoint: T_a_b")
    R, p = T[:3, :3], T[:3, 3]
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[:3, 3:] = _hat(p) @ R
    A[3:, 3:] = R
    return A


def apply_camera_twist(T_world_cam: np.ndarray, twist: np.ndarray, dt: float) -> np.ndarray:
    """Move a camera by a body twist held for dt seconds: T_world_cam @ se3_exp(twist * dt).

    `twist` (6,) is (vx, vy, vz, wx, wy, wz) in the camera frame (OpenCV axes), m/s and rad/s.
    """
    T = _check_T(T_world_cam, "apply_camera_twist: T_world_cam")
    xi = _check(twist, (6,), "apply_camera_twist: twist")
    return T @ se3_exp(xi * float(dt))

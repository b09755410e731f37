"""The outcome of a grasp-sim trial: pure functions over quantities the trial logs.

Success needs all three:
  1. the servo converged: it stopped because it settled (|twist| under control.settle_velocity
     for control.settle_window steps), not lost, not diverged, not at the step cap;
  2. the grasp was executed within tolerance at the fingertips: the TCP (the midpoint of the
     fingertips, robot.Panda.tcp_pose) when the fingers closed was within
     `tcp_position_m` (2 cm) of the stored grasp carried over to the instance's true pose, and
     its approach axis within `tilt_deg` (10 deg) of the stored grasp's, and no arm fault;
  3. the object was lifted at least `lift_m` (5 cm) above where it stood and was still held
     (touching both fingers) `grasp.hold_s` after the lift.
Failure reason, the first that applies:
    lost            the servo lost the target (too few pairs for control.lost_window steps)
    diverged        the servo was stopped for diverging (see `diverging`)
    not_converged   the servo did not settle before control.max_iterations
    wrong_rotation  the converged camera is turned about its optical axis by more than
                    `wrong_rotation_deg` from the ideal one, modulo the category's grasp
                    symmetry (never for a rotation-free grasp such as the mug's rim)
    arm_limit       the arm could not execute the grasp: no symmetric variant is reachable
                    inside the joint limits (IK), or a move stopped at a joint limit
    missed          the grasp was off the stored one (TCP error or tilt over tolerance), or
                    the fingers closed on nothing
    slipped         grasped within tolerance, but not lifted by lift_m or not held
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ...errors import ConfigError

FAILURE_REASONS = (
    "lost",
    "diverged",
    "not_converged",
    "wrong_rotation",
    "arm_limit",
    "missed",
    "slipped",
)
SERVO_STOPS = ("settled", "lost", "diverged", "max_iterations")


@dataclass(frozen=True)
class Tolerances:
    """What success is judged against (metres, degrees)."""

    tcp_position_m: float = 0.02
    tilt_deg: float = 10.0
    lift_m: float = 0.05
    wrong_rotation_deg: float = 45.0

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if not (isinstance(v, int | float) and v > 0):
                raise ConfigError(f"outcome tolerance {k}: must be > 0, got {v!r}")


@dataclass(frozen=True)
class GraspLog:
    """The logged quantities an outcome is judged from.

    servo_stop: one of SERVO_STOPS. roll_error_deg: the converged camera's roll about its
    optical axis relative to the ideal camera (`geometry.closest_roll_deg`), None if unknown.
    grasp_symmetry: the category's grasp is unchanged by turns of 360/n deg about the vertical
    (n = 1: no symmetry, 2: half turn, 0: any turn). arm_fault: IK found no reachable grasp
    or a grasp move stopped at a joint limit. attempted: a grasp was executed.
    tcp_error_m / tilt_deg: at the moment the fingers closed (None if not attempted).
    fingers_after_close / fingers_after_hold: how many fingers touched the object (0..2).
    lift_height_m: the object's height above where it stood, after the hold.
    """

    servo_stop: str
    roll_error_deg: float | None = None
    grasp_symmetry: int = 1
    arm_fault: bool = False
    attempted: bool = True
    tcp_error_m: float | None = None
    tilt_deg: float | None = None
    fingers_after_close: int = 0
    lift_height_m: float = 0.0
    fingers_after_hold: int = 0

    def __post_init__(self) -> None:
        if self.servo_stop not in SERVO_STOPS:
            raise ConfigError(
                f"servo_stop must be one of {', '.join(SERVO_STOPS)}, got {self.servo_stop!r}"
            )
        if isinstance(self.grasp_symmetry, bool) or not (
            isinstance(self.grasp_symmetry, int) and self.grasp_symmetry >= 0
        ):
            raise ConfigError(
                f"grasp_symmetry must be an integer >= 0, got {self.grasp_symmetry!r}"
            )


@dataclass(frozen=True)
class Outcome:
    """success, the first failure reason (None on success) and each criterion's verdict."""

    success: bool
    failure_reason: str | None
    converged: bool
    within_tolerance: bool
    lifted: bool
    held: bool

    def to_dict(self) -> dict:
        return asdict(self)


def symmetric_angle_deg(error_deg: float, symmetry: int) -> float:
    """|error| reduced by an n-fold symmetry: in [0, 180 / n] deg; 0 for symmetry 0 (any)."""
    if symmetry == 0:
        return 0.0
    period = 360.0 / symmetry
    e = float(error_deg) % period
    return min(e, period - e)


def approach_tilt_deg(T_world_a: np.ndarray, T_world_b: np.ndarray) -> float:  # noqa: N803
    """Angle (deg, 0..180) between the approach axes (z columns) of two gripper poses."""
    za = np.asarray(T_world_a, float)[:3, 2]
    zb = np.asarray(T_world_b, float)[:3, 2]
    c = float(np.dot(za, zb) / (np.linalg.norm(za) * np.linalg.norm(zb)))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def tcp_error(T_world_tcp: np.ndarray, T_world_grasp: np.ndarray) -> tuple[float, float]:  # noqa: N803
    """(position error m, approach tilt deg) of the executed TCP against the stored grasp."""
    d = np.asarray(T_world_tcp, float)[:3, 3] - np.asarray(T_world_grasp, float)[:3, 3]
    return float(np.linalg.norm(d)), approach_tilt_deg(T_world_tcp, T_world_grasp)


def diverging(errors, window: int = 10, factor: float = 2.0, floor: float = 0.5) -> bool:
    """The feature error (one value per step, NaN for a step without a result) has been above
    `factor` times its best value so far and above `floor` times its first value for the last
    `window` steps, and grew over them.

    The floor keeps a servo near its goal from reading as diverging: there the best error can
    be tiny (exactly 0 when, without a mask, the pairs sit on the still background), and any
    wobble is then "twice the best". Diverging means the error has climbed back to a sizeable
    share of where it started.
    """
    e = np.asarray(errors, float)
    if window < 2 or len(e) < window + 1:
        return False
    last = e[-window:]
    if not np.isfinite(last).all():
        return False
    seen = e[:-window][np.isfinite(e[:-window])]
    if not len(seen):
        return False
    limit = max(factor * float(seen.min()), floor * float(seen[0]))
    return bool((last > limit).all() and last[-1] > last[0])


def judge(log: GraspLog, tol: Tolerances = Tolerances()) -> Outcome:  # noqa: B008 - frozen
    """Success and failure reason of a trial (module docstring)."""
    converged = log.servo_stop == "settled"
    within = bool(
        log.attempted
        and not log.arm_fault
        and log.tcp_error_m is not None
        and log.tilt_deg is not None
        and log.tcp_error_m <= tol.tcp_position_m
        and log.tilt_deg <= tol.tilt_deg
    )
    lifted = bool(log.attempted and log.lift_height_m >= tol.lift_m)
    held = bool(log.attempted and log.fingers_after_hold == 2)
    success = converged and within and lifted and held
    reason = None
    if not success:
        turned = (
            log.roll_error_deg is not None
            and symmetric_angle_deg(log.roll_error_deg, log.grasp_symmetry) > tol.wrong_rotation_deg
        )
        if log.servo_stop in ("lost", "diverged"):
            reason = log.servo_stop
        elif not converged:
            reason = "not_converged"
        elif turned:
            reason = "wrong_rotation"
        elif log.arm_fault:
            reason = "arm_limit"
        elif not within or log.fingers_after_close == 0:
            reason = "missed"
        else:
            reason = "slipped"
    return Outcome(success, reason, converged, within, lifted, held)

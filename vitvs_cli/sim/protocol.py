"""Stop and convergence rules of a servoing run, as pure code: the authors' and servo-sim's own.

Two protocols, each with a preset per method family (`rules(protocol, method)`):

"authors" -- the rules of the authors' benchmark (AlessandroScherl/ViT-VS, catkin_ws/ibvs/src:
ibvs_standard.py for SIFT/ORB/AKAZE, vitvs_v2.py for ViT-VS; config/config.yaml):
  - no stop before iteration 300 (the iteration count after the step; the first check is after
    the 300th twist), except the divergence abort of the classical family;
  - velocity trend: over the last 200 filtered twists of successful steps, split into two
    windows of 100, the first window's mean |v| (x 1000: mm) is < 1 and mean |w| (degrees) is
    < 0.1, and both means of the second window exceed those of the first -> stop "settled".
    The authors' twist is a Gazebo velocity (per second); servo-sim's is per iteration (dt = 1
    by default): the thresholds apply to the twist as commanded, in its own time unit;
  - 1500 iterations -> stop "max_iterations";
  - converged (at the trend stop and at max iterations only) = translation and rotation error
    each below 10% of the initial ones (strict <); a divergence or a lost target never converges;
  - divergence: classical (sift, orb, akaze) when the translation error exceeds 5x the initial
    one, every iteration; vitvs at 2x, from iteration 300 on;
  - a step with fewer than 4 usable pairs is skipped: its twist is not recorded and the last
    applied twist is applied again (a run whose first step fails stops "lost"); vitvs stops
    "lost" after 10 such steps in a row (the authors abort after 10 consecutive failures).
  Order of the checks after each step, as in is_visual_servoing_done: (classical divergence),
  iteration gate, divergence, trend, max iterations.

"strict" -- servo-sim's rules before this module (servo_run.run_one), kept exactly: after each
step, count lost (not ok) and calm (ok and |twist| < settle_velocity, the 6-vector norm) steps;
stop "lost" after lost_window lost steps in a row, "settled" after settle_window calm ones,
"diverged" when the translation error exceeds divergence_factor x the initial one (every
iteration), "max_iterations" at max_iterations; a step that is not ok applies its (zero) twist.
Converged = the 10% test on the final pose, whatever the stop reason.

dvs and pbvs have no counterpart in the authors' code; under "authors" they use the classical
family's rules (a baseline that may run away early is aborted at 5x, not left to wander for
300 iterations).

Usage, per run (see `StopMonitor`):
    monitor = StopMonitor(rules("authors", "orb"), t_init, r_init)
    for it in range(rules.max_iterations):
        step = controller.step(...)
        ok = usable(step, monitor.rules.min_pairs)
        v = monitor.command(step.twist, ok)       # the twist to apply (None: stop, lost)
        T = apply(T, v); t, r = pose_error(T, goal)
        d = monitor.update(it + 1, v, ok, t, r)
        if d.stop: break                           # d.reason, d.converged
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import PROTOCOLS, StrictConfig
from ..errors import ConfigError

CLASSICAL = ("sift", "orb", "akaze")
#: Method families of the authors' rules: vitvs (vitvs_v2.py) and classical (ibvs_standard.py).
FAMILIES = {"vitvs": "vitvs", "sift": "classical", "orb": "classical", "akaze": "classical"}
FAMILIES.update({"dvs": "classical", "pbvs": "classical"})


@dataclass(frozen=True)
class StopRules(StrictConfig):
    """One protocol's rules for one method family.

    min_iterations: no stop (other than an early divergence) before this iteration count.
    max_iterations: stop at this iteration count.
    trend_window: windows of the velocity-trend stop (two of this many twists), 0 = off.
    trend_translation_mm, trend_rotation_deg: the first window's mean speed limits.
    settle_velocity, settle_window: the strict "settled" rule (|twist| below the velocity for
        settle_window ok steps in a row), settle_window 0 = off.
    lost_window: stop "lost" after this many not-ok steps in a row, 0 = never.
    divergence_factor: stop "diverged" when the translation error > factor x initial.
    divergence_from: first iteration count at which divergence is checked (1 = every one).
    reapply_on_lost: a not-ok step applies the last applied twist again (authors) instead of
        its own (zero) twist, and is left out of the trend windows.
    min_pairs: usable pairs a step needs to count as ok.
    converge_on_any_stop: converged is the 10% test whatever the reason (strict), or only at
        "settled" and "max_iterations" (authors).
    fraction: the 10% of the convergence test.
    """

    config_name = "protocol"

    protocol: str = "authors"
    family: str = "vitvs"
    min_iterations: int = 300
    max_iterations: int = 1500
    trend_window: int = 100
    trend_translation_mm: float = 1.0
    trend_rotation_deg: float = 0.1
    settle_velocity: float = 1e-4
    settle_window: int = 0
    lost_window: int = 10
    divergence_factor: float = 2.0
    divergence_from: int = 300
    reapply_on_lost: bool = True
    min_pairs: int = 4
    converge_on_any_stop: bool = False
    fraction: float = 0.1

    def __post_init__(self) -> None:
        if self.protocol not in PROTOCOLS:
            raise ConfigError(
                f"protocol must be one of {', '.join(PROTOCOLS)}, got {self.protocol!r}"
            )
        for name in ("min_iterations", "trend_window", "settle_window", "lost_window"):
            if getattr(self, name) < 0:
                raise ConfigError(f"protocol: {name} must be >= 0, got {getattr(self, name)}")
        for name in ("max_iterations", "divergence_from", "min_pairs"):
            if getattr(self, name) < 1:
                raise ConfigError(f"protocol: {name} must be >= 1, got {getattr(self, name)}")
        if self.max_iterations < self.min_iterations:
            raise ConfigError(
                f"protocol {self.protocol}: max_iterations must be >= {self.min_iterations} "
                f"(no stop before iteration {self.min_iterations}), got {self.max_iterations}"
            )
        if not self.divergence_factor > 1:
            raise ConfigError(
                f"protocol: divergence_factor must be > 1, got {self.divergence_factor}"
            )
        if not self.settle_velocity > 0:
            raise ConfigError(f"protocol: settle_velocity must be > 0, got {self.settle_velocity}")
        if not 0 < self.fraction < 1:
            raise ConfigError(f"protocol: fraction must be in (0, 1), got {self.fraction}")

    def converged(self, reason: str, t: float, r: float, t_init: float, r_init: float) -> bool:
        """The run's verdict at stop `reason` with errors (t, r) of the final pose."""
        if not self.converge_on_any_stop and reason not in ("settled", "max_iterations"):
            return False
        return bool(t < self.fraction * t_init and r < self.fraction * r_init)


def rules(
    protocol: str,
    method: str,
    *,
    max_iterations: int = 1500,
    settle_velocity: float = 1e-4,
    settle_window: int = 10,
    lost_window: int = 10,
    divergence_factor: float = 2.0,
) -> StopRules:
    """The preset of `protocol` ("authors" or "strict") for `method`.

    The keyword arguments are servo-sim's ServoConfig fields; "strict" uses them all, "authors"
    only max_iterations (its other numbers are the authors')."""
    if method not in FAMILIES:
        raise ConfigError(f"unknown method {method!r}; expected one of {', '.join(FAMILIES)}")
    family = FAMILIES[method]
    if protocol == "strict":
        return StopRules(
            protocol="strict",
            family=family,
            min_iterations=0,
            max_iterations=max_iterations,
            trend_window=0,
            settle_velocity=settle_velocity,
            settle_window=settle_window,
            lost_window=lost_window,
            divergence_factor=divergence_factor,
            divergence_from=1,
            reapply_on_lost=False,
            min_pairs=3,  # ibvs.MIN_POINTS: step.ok as it is
            converge_on_any_stop=True,
        )
    if protocol != "authors":
        raise ConfigError(f"protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
    classical = family == "classical"
    return StopRules(
        protocol="authors",
        family=family,
        max_iterations=max_iterations,
        settle_window=0,
        lost_window=0 if classical else 10,
        divergence_factor=5.0 if classical else 2.0,
        divergence_from=1 if classical else 300,
    )


def usable(step, min_pairs: int) -> bool:
    """Whether a controller step (controllers.base.StepResult) counts as ok for the rules:
    step.ok and at least `min_pairs` of its points used (step.ibvs.used); a method that servos
    on no point set (its `used` is empty, e.g. PBVS on poses) by step.ok alone. Photometric VS
    counts its pixels. No method name is asked."""
    used = np.asarray(step.ibvs.used)
    return bool(step.ok and (used.size == 0 or int(used.sum()) >= min_pairs))


@dataclass(frozen=True)
class Decision:
    """After one step: stop or go on; when stopping, why and whether the run converged."""

    stop: bool
    reason: str | None = None
    converged: bool | None = None


GO = Decision(False)


class StopMonitor:
    """The stop rules of one run, fed once per iteration.

    t_init, r_init: translation (any unit) and rotation (any unit) errors of the start pose
    (per run: the authors' vitvs script kept those of its first run for all runs; not copied).
    """

    def __init__(self, stop_rules: StopRules, t_init: float, r_init: float):
        self.rules = stop_rules
        self.t_init, self.r_init = float(t_init), float(r_init)
        self.last_twist: np.ndarray | None = None
        n = 2 * stop_rules.trend_window
        self._speeds = np.zeros((max(n, 1), 2))  # ring of (mm, deg) of the recorded twists
        self._count = 0
        self.lost = 0
        self.calm = 0

    def command(self, twist: np.ndarray, ok: bool) -> np.ndarray | None:
        """The twist to apply this iteration: the step's own, or (authors, step not ok) the last
        applied one; None when there is none yet (then call `update` with ok=False and stop)."""
        if ok or not self.rules.reapply_on_lost:
            return np.asarray(twist, np.float64)
        return None if self.last_twist is None else self.last_twist.copy()

    def _record(self, twist: np.ndarray) -> None:
        n = len(self._speeds)
        self._speeds[self._count % n] = (
            1000.0 * np.linalg.norm(twist[:3]),
            np.degrees(np.linalg.norm(twist[3:])),
        )
        self._count += 1

    def trend_turned(self) -> bool:
        """The velocity-trend test on the recorded twists (False until 2 windows are full)."""
        w = self.rules.trend_window
        if w == 0 or self._count < 2 * w:
            return False
        n = len(self._speeds)
        idx = (self._count - 2 * w + np.arange(2 * w)) % n  # oldest first
        s = self._speeds[idx]
        (t1, r1), (t2, r2) = s[:w].mean(axis=0), s[w:].mean(axis=0)
        r = self.rules
        return bool(
            t1 < r.trend_translation_mm and r1 < r.trend_rotation_deg and t2 > t1 and r2 > r1
        )

    def _stop(self, reason: str, t: float, r: float) -> Decision:
        return Decision(True, reason, self.rules.converged(reason, t, r, self.t_init, self.r_init))

    def update(
        self, iteration: int, applied: np.ndarray | None, ok: bool, t_err: float, r_err: float
    ) -> Decision:
        """After step `iteration` (1-based: steps done so far): `applied` the twist applied this
        iteration (None: none could be, the run stops "lost"), `ok` whether the step had enough
        pairs, (t_err, r_err) the errors of the pose after it."""
        R = self.rules
        if applied is None:
            return self._stop("lost", t_err, r_err)
        applied = np.asarray(applied, np.float64)
        self.last_twist = applied.copy()
        self.lost = 0 if ok else self.lost + 1
        if R.protocol == "strict":
            self.calm = (
                self.calm + 1 if ok and np.sqrt(applied @ applied) < R.settle_velocity else 0
            )
        elif ok:
            self._record(applied)
        diverged = t_err > R.divergence_factor * self.t_init
        if R.lost_window and self.lost >= R.lost_window:
            return self._stop("lost", t_err, r_err)
        if R.settle_window and self.calm >= R.settle_window:
            return self._stop("settled", t_err, r_err)
        if diverged and iteration >= R.divergence_from:
            return self._stop("diverged", t_err, r_err)
        if iteration < R.min_iterations:
            return GO
        if self.trend_turned():
            return self._stop("settled", t_err, r_err)
        if iteration >= R.max_iterations:
            return self._stop("max_iterations", t_err, r_err)
        return GO

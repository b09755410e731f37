"""The controller protocol: one observation in, one twist out, whatever the method.

    ctrl.reset(seed)                          before each run: filters cleared, pairs re-seeded
    res = ctrl.step(Observation(image, depth, mask, T_world_cam))
    res.twist                                 (6,) (vx, vy, vz, wx, wy, wz), camera frame
    ctrl.describe_config()                    JSON-able: what really runs (for config.json)

`ctrl.inputs` says what a step reads, so a world builds only that (no render for PBVS, grey
renders for the sparse baselines, a depth image only where a function will not do); the run
loops never ask which method they hold.

Every StepResult.timings has the keys TIMING_KEYS (seconds; features + matching + control is
the step), and may break "features" down further (ViT-VS dense: preprocess, backbone,
binning). ViT-VS with a refinement stage (ViTVSConfig.refine_mode other than "none") adds "refine"
(then features + matching + refine + control is the step) and its breakdown "refine_<stage>".
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import ConfigError
from ..ibvs import IbvsResult
from ..matching import Correspondences

#: Stage timings every controller reports (seconds).
TIMING_KEYS = ("features", "matching", "control")

#: A depth image (H, W) in metres (0/NaN unknown), or a function of pixels (N, 2) -> Z (N,).
Depth = np.ndarray | Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Inputs:
    """What a controller's step reads from an Observation.

    image: "rgb" ((H, W, 3) uint8), "grey" ((H, W) uint8 preferred, RGB accepted) or None.
    depth: "image" (an (H, W) array), "any" (an array or a function of pixels) or None.
    pose: whether it needs the true T_world_cam (only a simulator has it).
    """

    image: str | None = "rgb"
    depth: str | None = "any"
    pose: bool = False


@dataclass(frozen=True)
class Observation:
    """One view of the world at one control step.

    image: (H, W, 3) uint8 RGB or (H, W) uint8 grey. depth: see `Depth`. mask: optional
    (H, W) foreground of the current view. T_world_cam: the true camera pose (4, 4), where
    the world knows it. Fields a controller does not read (its `inputs`) may be None.
    """

    image: np.ndarray | None = None
    depth: Depth | None = None
    mask: np.ndarray | None = None
    T_world_cam: np.ndarray | None = None


def unpack(observation, depth=None, mask=None) -> tuple:
    """(image, depth, mask) from step(Observation) or the positional step(image, depth, mask)."""
    if isinstance(observation, Observation):
        if depth is not None or mask is not None:
            raise ConfigError("step: give an Observation or (image, depth, mask), not both")
        return observation.image, observation.depth, observation.mask
    return observation, depth, mask


@dataclass(frozen=True)
class StepResult:
    """One control step: the twist to command, and why.

    twist: (6,) camera twist (vx, vy, vz, wx, wy, wz) in m/s and rad/s: the camera's body
        velocity, in its own frame with OpenCV's axes (x right, y down, z forward along the
        optical axis), that moves it toward the desired view (command it as it is).
    ok: False when there were not enough usable features (twist is then zero). True says a
        twist could be computed from the pairs, not that the view shows the desired scene: a
        view of something else still matches best buddies and gives a twist.
    status: "ok" or why not: "not_enough_features" (too few pairs), "unknown_depth" (pairs
        enough, but too few with a known depth).
    correspondences: the matched pairs (empty for methods without matching).
    ibvs: the control law's result (error, used points, raw twist).
    timings: seconds per stage: TIMING_KEYS, and possibly a breakdown of "features" (and
        "refine" with its breakdown, see the module).
    refine_status: the refinement's hand-over decision (refine.RefineResult.status): "off"
        (no refinement, or a method without one), "waiting", "refined" or "fallback:<why>".
    coarse: the coarse pairs before refinement (None where the method has none; the same
        pairs as `correspondences` unless refine_status is "refined").
    """

    twist: np.ndarray
    ok: bool
    status: str
    correspondences: Correspondences
    ibvs: IbvsResult
    timings: dict = field(default_factory=dict)
    refine_status: str = "off"
    coarse: Correspondences | None = None

    @property
    def error_norm(self) -> float:
        """|e| of the step in normalised image coordinates (about pixels / fx; NaN where the
        method has no feature error)."""
        return self.ibvs.error_norm

    @property
    def pixel_error_px(self) -> float:
        """Median distance in pixels between the desired and the current point of the pairs
        the control law used (those with a depth, or all with `unknown_depth_m`; NaN when it
        used none, e.g. a step with status "unknown_depth"): what a robot loop can stop on,
        e.g. below 0.5 px for a few steps; it does not depend on the gain, as the twist does."""
        c = self.correspondences
        d = np.linalg.norm(c.current_px - c.desired_px, axis=1)
        used = np.asarray(self.ibvs.used, bool)
        if used.shape == d.shape:  # the pairs with a known depth, those the law steered on
            d = d[used]
        return float(np.median(d)) if len(d) else float("nan")


@runtime_checkable
class Controller(Protocol):
    """What every servoing method provides (ViTVS, PhotometricVS, PbvsController)."""

    inputs: Inputs

    def reset(self, seed: int | None = None) -> None: ...

    def step(self, observation: Observation) -> StepResult: ...

    def describe_config(self) -> dict: ...

"""`ViTVS`: desired image in, camera twist out. The one controller for every world.

    vs = ViTVS(desired_rgb, intrinsics, ViTVSConfig(backbone="dense-sift"))
    rot = vs.compensate_rotation(rgb)          # once, before the loop: roll by rot.roll_deg
    while True:
        out = vs.step(rgb, depth)              # out.twist: (vx, vy, vz, wx, wy, wz), camera frame
        ...                                    # (or vs.step(Observation(rgb, depth, mask)))

The desired view is described once. Each step draws its K pairs from a generator seeded by
`config.seed`, so a run is reproducible; `reset()` clears the velocity filter and re-seeds.
Dense backbones (DINOv2, dense-sift) use best-buddy matching, refined below the patch grid by
`config.refine_mode` (`local` unless told; "none" is the paper's method; vitvs_cli/refine.py);
"sift", "orb" and "akaze" run the classical sparse baselines through the same control law.
Rotation compensation scores the candidate angles with `config.score_name` (`rotation_score`;
geometric unless told) through one loop for both kinds (rotation.compensate_rotation).
ViTVS implements the Controller protocol of vitvs_cli/controllers/base.py.
"""

from __future__ import annotations

import time

import numpy as np

from ..camera import Intrinsics
from ..config import ViTVSConfig, check_seed
from ..errors import ConfigError, NotEnoughFeaturesError, ShapeError
from ..features import DenseExtractor, build_backbone
from ..features.base import Backbone, check_rgb
from ..features.sparse import SparseMatcher
from ..ibvs import MIN_POINTS, EmaFilter, ibvs_step
from ..io import check_depth
from ..matching import Correspondences, grid_valid, match_descriptors
from ..refine import Refiner, RefineResult
from ..rotation import (
    DenseCandidates,
    RotationResult,
    SparseCandidates,
    candidate_angles,
    compensate_rotation,
)
from .base import Depth, Inputs, Observation, StepResult, unpack


def _check_mask(mask: np.ndarray | None, shape: tuple[int, int], name: str):
    if mask is None:
        return None
    mask = np.asarray(mask)
    if mask.shape != shape:
        raise ShapeError(f"{name}: shape {mask.shape} does not match the image {shape}")
    if not (mask.dtype == bool or np.issubdtype(mask.dtype, np.number)):
        raise ShapeError(f"{name}: expected a bool or numeric (H, W) array, got dtype {mask.dtype}")
    return mask > 0


class ViTVS:
    """Visual servoing controller with a cached desired view.

    desired_rgb: (H, W, 3) uint8 (the sparse baselines also take (H, W) grey, which spares
        them a conversion). intrinsics: the camera of desired and current images.
    desired_mask: optional (H, W) foreground mask of the desired image (e.g. from SAM).
    backbone: optional pre-built dense backbone to share between controllers (its name and
        input size must match the config).
    require_features: refuse (NotEnoughFeaturesError) a desired view with fewer features than
        the control law needs (a blank image); False lets it through, for matching alone
        (`vitvs match` reports 0 pairs).
    """

    def __init__(
        self,
        desired_rgb: np.ndarray,
        intrinsics: Intrinsics,
        config: ViTVSConfig = ViTVSConfig(),  # noqa: B008 - frozen, immutable
        desired_mask: np.ndarray | None = None,
        backbone: Backbone | None = None,
        require_features: bool = True,
    ):
        if not isinstance(config, ViTVSConfig):
            raise ConfigError(
                f"ViTVS: config must be a ViTVSConfig (e.g. ViTVSConfig(backbone=...)), "
                f"got {type(config).__name__}"
            )
        if not isinstance(intrinsics, Intrinsics):
            raise ConfigError(
                "ViTVS: intrinsics must be a vitvs_cli.camera.Intrinsics(fx, fy, cx, cy, width, "
                f"height), got {type(intrinsics).__name__}"
            )
        if backbone is not None and not isinstance(backbone, Backbone):
            raise ConfigError(
                "ViTVS: backbone must be a built Backbone (features.build_backbone) to share; "
                f"name it in the config instead, got {type(backbone).__name__}"
            )
        self.config = config
        self.intrinsics = intrinsics
        # a private, read-only copy: a camera driver that reuses its frame buffer must not
        # change the goal under the stages that read the desired pixels later (refine)
        desired = np.array(check_rgb(desired_rgb, "desired image", config.is_sparse))
        desired.setflags(write=False)
        self._desired_rgb = desired
        if self.desired_rgb.shape[:2] != intrinsics.size:
            raise ShapeError(
                f"desired image is {self.desired_rgb.shape[1]}x{self.desired_rgb.shape[0]}, "
                f"intrinsics say {intrinsics.width}x{intrinsics.height}"
            )
        # the sparse baselines read grey images (a grey render costs a third of a colour one)
        self.inputs = Inputs(image="grey" if config.is_sparse else "rgb", depth="any")
        self.desired_mask = _check_mask(desired_mask, intrinsics.size, "desired mask")
        if self.desired_mask is not None and not self.desired_mask.any():
            raise ShapeError("desired mask is empty: nothing to servo on")
        self._ema = EmaFilter(config.alpha, start=config.ema_start)
        self._rng = np.random.default_rng(config.seed)
        if config.is_sparse:
            self.extractor = None
            self._sparse = SparseMatcher(
                config.backbone, config.num_pairs, features=config.features
            )
            self._desired = self._sparse.detect(self.desired_rgb, self.desired_mask)
            self._refiner = None  # ViTVSConfig refuses refinement for sparse backbones
            self._candidates = SparseCandidates(self._sparse, self._desired)
        else:
            if backbone is None:
                backbone = build_backbone(
                    config.backbone,
                    config.input_size,
                    config.layer,
                    config.facet,
                    config.stride,
                    config.weights,
                    config.device,
                )
            elif (backbone.name, backbone.input_size, backbone.stride) != (
                config.backbone,
                config.input_size,
                config.stride,
            ):
                raise ConfigError(
                    f"shared backbone is {backbone.name} at {backbone.input_size} px, stride "
                    f"{backbone.stride}; the config asks for {config.backbone} at "
                    f"{config.input_size} px, stride {config.stride}"
                )
            self.extractor = DenseExtractor(backbone, config.beta)
            self._desired = self.extractor.describe([self.desired_rgb])
            self._refiner = Refiner(
                config.refine_config,
                self.desired_rgb,
                self._desired,
                self.desired_mask,
                self.extractor,
            )
            self._candidates = DenseCandidates(
                self.extractor, self._desired, config.cutoff, self.desired_mask
            )
            if self._candidates.population == 0:
                raise ShapeError(
                    "desired mask covers no patch of the feature grid "
                    f"{self._desired.grid[1]}x{self._desired.grid[0]}: nothing to match on"
                )
        if require_features:
            self._check_desired_features()

    @property
    def desired_rgb(self) -> np.ndarray:
        """The desired view (read-only; set at construction)."""
        return self._desired_rgb

    @desired_rgb.setter
    def desired_rgb(self, _value) -> None:
        raise AttributeError(
            "ViTVS.desired_rgb is set at construction (its features are cached): for another "
            "goal build a new ViTVS (with a dense backbone, ViTVS(..., "
            "backbone=vs.extractor.backbone) shares the loaded network)"
        )

    def _check_desired_features(self) -> None:
        """A desired view with fewer features than the control law's MIN_POINTS points (a blank
        or flat image; for a dense backbone: patches with a descriptor that can be compared)
        could never give a twist: refuse it here rather than answer every step ok=False."""
        where = " inside the desired mask" if self.desired_mask is not None else ""
        if self.extractor is None:
            n = len(self._desired[0])
            found = f"{n} {self.config.backbone} keypoints{where}"
        else:
            n = int(grid_valid(self._desired, self.desired_mask).sum())
            g = self._desired.grid
            found = f"{n} of its {g[1]}x{g[0]} patches have texture{where}"
        if n < MIN_POINTS:
            raise NotEnoughFeaturesError(
                f"desired image: {found} (too little texture, or a blank image?); servoing "
                f"and rotation scoring need at least {MIN_POINTS}"
            )

    def describe_config(self) -> dict:
        """The resolved configuration including the backbone's own description."""
        feat = self._sparse.config() if self.extractor is None else self.extractor.config()
        return {"controller": self.config.resolved().to_dict(), "features": feat}

    def reset(self, seed: int | None = None) -> None:
        """Clear the velocity filter and restart the random pair selection (from `seed`, or
        the config's seed)."""
        self._ema.reset()
        self._rng = np.random.default_rng(self.config.seed if seed is None else check_seed(seed))

    def clear_velocity(self) -> None:
        """Forget the filtered velocity (after the robot stopped: the next twist is not blended
        with the old one); the pair selection goes on, so a retry draws other pairs."""
        self._ema.reset()

    def _current_mask(self, rgb: np.ndarray, mask):
        return _check_mask(mask, rgb.shape[:2], "current mask")

    def match(self, rgb: np.ndarray, mask: np.ndarray | None = None) -> Correspondences:
        """Correspondences between the desired view and `rgb` (advances the pair generator):
        the refined pairs where `config.refine` refines them, else the coarse ones."""
        return self._match(rgb, mask)[0].correspondences

    def match_refined(self, rgb: np.ndarray, mask: np.ndarray | None = None) -> RefineResult:
        """The pairs to servo on with the coarse ones and the refinement's status (see
        refine.RefineResult; status "off" without refinement, and for sparse backbones)."""
        return self._match(rgb, mask)[0]

    def _match(self, rgb: np.ndarray, mask) -> tuple[RefineResult, float, float]:
        """(refinement result, seconds spent describing the current image, seconds spent
        refining)."""
        rgb = check_rgb(rgb, "current image", self.config.is_sparse)
        mask = self._current_mask(rgb, mask)
        if self.extractor is None:
            t0 = time.perf_counter()
            cur = self._sparse.detect(rgb, mask)
            t1 = time.perf_counter()
            corr = self._sparse.match_features(self._desired, cur)
            return RefineResult(corr, corr, "off"), t1 - t0, 0.0
        cur = self.extractor.describe([rgb])
        t_features = sum(self.extractor.timings.values())
        coarse = match_descriptors(
            self._desired, cur, self.config.match, self._rng, self.desired_mask, mask
        )
        t0 = time.perf_counter()
        ref = self._refiner.refine(rgb, coarse, cur, mask, self._rng)
        return ref, t_features, time.perf_counter() - t0

    def compensate_rotation(
        self, rgb: np.ndarray, mask: np.ndarray | None = None
    ) -> RotationResult:
        """The in-plane rotation (degrees, counter-clockwise as displayed) that best aligns the
        current image with the desired one; roll the camera by +roll_deg about its optical axis
        (angle_deg, the quarter turn, plus with config.fine_roll the fitted residual).

        Scored with `config.rotation` (score, margin rule, K of the paper score) for dense and
        sparse backbones alike; the coarse pairs decide (no refinement). A result with
        decided=False (a featureless view) has angle_deg 0.0: no roll; see RotationResult.
        """
        rgb = check_rgb(rgb, "current image", self.config.is_sparse)
        mask = self._current_mask(rgb, mask)
        cfg = self.config.rotation
        angles = candidate_angles(cfg.angles)
        return compensate_rotation(
            self._candidates, rgb, angles=angles, config=cfg, current_mask=mask
        )

    def step(
        self,
        observation: Observation | np.ndarray,
        depth: Depth | None = None,
        mask: np.ndarray | None = None,
    ) -> StepResult:
        """Match, then one IBVS step: `step(Observation(rgb, depth, mask))`, or the same as
        `step(rgb, depth, mask)`.

        depth: (H, W) metric Z of `rgb` (0/NaN = unknown), or a function mapping pixels (N, 2)
        (u, v) to their Z (N,), for simulators that know depth analytically (e.g.
        `Frame.depth_at` of the poster renderer).

        Returns a StepResult: `twist` is the camera's body velocity (m/s, rad/s; camera frame,
        x right, y down, z forward) toward the desired view, after the velocity filter and the
        clamp; `ok`/`status` say whether it could be computed (else it is zero and the filter
        is left as it was).
        """
        rgb, depth, mask = unpack(observation, depth, mask)
        if self.config.num_pairs < MIN_POINTS:  # match() is fine with 1 or 2 pairs; this is not
            raise ConfigError(
                f"step: num_pairs is {self.config.num_pairs}, but an IBVS step needs at least "
                f"{MIN_POINTS} pairs for the 6 degrees of freedom (no twist could ever be made)"
            )
        t0 = time.perf_counter()
        rgb = check_rgb(rgb, "current image", self.config.is_sparse)
        if rgb.shape[:2] != self.intrinsics.size:
            raise ShapeError(
                f"current image is {rgb.shape[1]}x{rgb.shape[0]}, intrinsics say "
                f"{self.intrinsics.width}x{self.intrinsics.height}"
            )
        if depth is None:
            raise ShapeError("step: needs the depth of the current image (an array or function)")
        if not callable(depth):
            depth = check_depth(depth, rgb.shape[:2])
        ref, t_features, t_refine = self._match(rgb, mask)
        corr = ref.correspondences
        t1 = time.perf_counter()
        res = ibvs_step(
            corr.desired_px, corr.current_px, depth, self.intrinsics, self.config.ibvs, self._ema
        )
        t2 = time.perf_counter()
        timings = dict(self.extractor.timings) if self.extractor is not None else {}
        if self.config.refine_mode != "none":  # the paper's method keeps its keys
            timings.update(ref.timings)  # refine_<stage>: a breakdown of "refine"
            timings["refine"] = t_refine
        timings["features"] = t_features
        timings["matching"] = (t1 - t0) - t_features - t_refine
        timings["control"] = t2 - t1
        return StepResult(res.twist, res.ok, res.status, corr, res, timings, ref.status, ref.coarse)

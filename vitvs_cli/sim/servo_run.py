"""The planar-poster servoing benchmark: one run per initial pose (a runs.Experiment).

A run: render the current view at the sampled pose, (vitvs only) compensate the in-plane
rotation, then step the controller and move the camera by exp(twist * dt) until the stop rules
of the protocol (vitvs_cli/sim/protocol.py: "authors" or "strict") say stop. Metrics are
against the desired pose and the ideal PBVS trajectory from the same start.

What the protocol changes besides the stop rules (ServoConfig.protocol):
    authors   rotation compensation rolls the camera by each candidate angle about its optical
              axis and renders each candidate view (the authors' find_and_set_best_pose),
              scored with K = ROLL_SCORING_PAIRS pairs; --perturb uses the authors' texture
              stream (sim/perturb.AuthorsTextures: their texture i for pose i - 1, generated
              once per process); the initial errors of the stop rules are those of the
              (rolled) start; the controller runs the authors' options (config.AUTHORS_CONTROLLER)
    strict    servo-sim's own rules: the current image is rotated (rotation.compensate_rotation),
              --perturb draws a per-run seed (sim/perturb.perturb), initial errors of the
              sampled pose

Re-check (--rotation-recheck, off by default; under "authors" an extension beyond the paper):
once the feature error stops falling (rotation.Recheck: the plateau rule and its floor), the
candidate rolls are scored again from the current pose, the protocol's way, and a winning turn
other than 0 rolls the camera about its optical axis; the pose after that iteration is the
rolled one, and rotation["rechecks"] records what happened.

Run directory (see vitvs_cli/runs.py): config.json ("scene", "servo", "protocol" (the stop
rules), "perturbation", "poses", "controller", ...), runs.jsonl (records.ServoRunRecord),
traj/run_<id>.npz (poses (N+1, 4, 4), twists (N, 6), feature error (N,), pairs (N,),
pbvs_poses, T_world_goal), rrd/run_<id>.rrd.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .. import __version__
from ..config import ServoConfig
from ..controllers import Observation
from ..errors import ConfigError
from ..geometry import apply_camera_twist, closest_roll_deg, pose_error, roll, wrap_deg
from ..ibvs import EmaFilter, clamp_twist
from ..records import STOP_REASONS, ServoRunRecord, rotation_record
from ..refine import RefineTally
from ..runs import BatchResult, ItemResult, check_record_every, item_seed, run_batch
from .metrics import run_metrics
from .poses import benchmark_poses
from .poster import PosterRenderer
from .protocol import StopMonitor, StopRules, usable
from .scene import SceneConfig

__all__ = [
    "ROLL_SCORING_PAIRS",
    "RolledViews",
    "STOP_REASONS",
    "ServoConfig",
    "ServoExperiment",
    "World",
    "compensate_by_roll",
    "pbvs_trajectory",
    "roll",
    "run_benchmark",
    "run_one",
    "start_poses",
    "stop_rules",
]

#: K while scoring the candidate rolls (the authors raise num_pairs to 48 for the four trial
#: poses, vitvs_v2.py find_and_set_best_pose, then set it back to 24).
ROLL_SCORING_PAIRS = 48


def strict_perturb_seed(seed: int, run_id: int) -> int:
    """The perturbation seed of run `run_id` under --protocol strict (a texture drawn per run,
    not the authors' stream): every script that draws "servo-sim's seeded textures" uses it."""
    return item_seed(seed + 1_000_003, run_id)


def stop_rules(cfg: ServoConfig, method: str | None = None) -> StopRules:
    """The stop rules of cfg's protocol for its method (or `method`: "pbvs" for the reference)."""
    return cfg.stop_rules(method)


def pbvs_trajectory(T_start: np.ndarray, T_goal: np.ndarray, cfg: ServoConfig) -> np.ndarray:
    """Poses (N+1, 4, 4) of the ideal PBVS run with the same gain, filter, clamp and stopping."""
    from ..controllers.pbvs import pbvs_twist

    c = cfg.controller
    ema = EmaFilter(c.alpha)  # as controllers.PbvsController's (PBVS is its own reference)
    T = T_start.copy()
    poses = [T]
    mon = StopMonitor(stop_rules(cfg, "pbvs"), *pose_error(T_start, T_goal))
    for it in range(cfg.max_iterations):
        v = clamp_twist(ema(pbvs_twist(T, T_goal, cfg.control_gain)), c.max_velocity)
        T = apply_camera_twist(T, v, cfg.dt)
        poses.append(T)
        if mon.update(it + 1, v, True, *pose_error(T, T_goal)).stop:
            break
    return np.stack(poses)


def build_controller(cfg: ServoConfig, renderer: PosterRenderer, T_goal: np.ndarray, desired):
    """The method's controller with the desired view (rendered at T_goal) cached."""
    K = renderer.scene.intrinsics
    c = cfg.controller
    if cfg.method == "pbvs":
        from ..controllers import PbvsController

        return PbvsController(T_goal, cfg.control_gain, c.alpha, c.max_velocity)
    if cfg.method == "dvs":
        from ..controllers import PhotometricVS

        return PhotometricVS(desired.rgb, desired.depth, K, cfg.dvs)
    from ..controllers import ViTVS
    from ..errors import NotEnoughFeaturesError

    if c.is_sparse:  # the classical baselines work in grey: a grey desired view too
        desired = renderer.render(T_goal, grey=True)
    try:
        return ViTVS(desired.image, K, c)
    except NotEnoughFeaturesError as e:
        poster = renderer.scene.poster_image or "the built-in poster"
        raise NotEnoughFeaturesError(f"the desired view of {poster}: {e}") from None


class World:
    """Per-process state shared by all runs of one configuration: renderer, texture, the
    controller with its desired view."""

    def __init__(self, scene: SceneConfig, cfg: ServoConfig):
        self.scene, self.cfg = scene, cfg
        self.texture = scene.load_texture()
        self.renderer = PosterRenderer(scene, self.texture, texture_filter=cfg.texture_filter)
        self.T_goal = scene.T_world_desired
        self.desired = self.renderer.render(self.T_goal)
        self._controller = build_controller(cfg, self.renderer, self.T_goal, self.desired)
        self.inputs = self._controller.inputs
        self.recordable = self.inputs.image is not None
        self.rules = stop_rules(cfg)
        self._authors_textures = None
        self._roll_candidates = None

    def authors_textures(self):
        """The authors' perturbed texture stream of this poster (sim/perturb.AuthorsTextures),
        generated once per process and kept: its get(k) is the texture for pose k."""
        if self._authors_textures is None:
            from .perturb import AuthorsTextures

            self._authors_textures = AuthorsTextures(self.texture, mode=self.cfg.perturb)
        return self._authors_textures

    def roll_candidates(self):
        """The run controller's matcher as a rotation.CandidateMatcher (all pairs of an
        unrotated view: DenseCandidates or SparseCandidates), built once; compensate_by_roll
        feeds it the rendered views of the rolled camera."""
        if self._roll_candidates is None:
            from ..features.sparse import SparseMatcher
            from ..rotation import DenseCandidates, SparseCandidates

            ctrl = self._controller
            c = ctrl.config
            if ctrl.extractor is not None:
                desired = ctrl.extractor.describe([ctrl.desired_rgb])
                self._roll_candidates = DenseCandidates(
                    ctrl.extractor, desired, c.cutoff, ctrl.desired_mask
                )
            else:
                m = SparseMatcher(c.backbone, c.num_pairs, features=c.features)
                self._roll_candidates = SparseCandidates(m, m.detect(ctrl.desired_rgb))
        return self._roll_candidates

    def describe(self) -> dict:
        """What the controller really runs (backbone, weights file, ...) for config.json."""
        return self._controller.describe_config()

    def close(self) -> None:
        pass

    def controller(self, run_id: int = 0):
        """The controller, reset for run `run_id` (the desired view stays cached).

        Each run draws its pairs from its own stream, seeded by (seed, run id)."""
        self._controller.reset(seed=item_seed(self.cfg.seed, run_id))
        return self._controller

    def observe(self, renderer: PosterRenderer, T: np.ndarray):
        """(Observation at camera pose T with what the controller reads, the frame or None)."""
        inputs = self.inputs
        frame = None
        if inputs.image is not None:
            frame = renderer.render(T, grey=inputs.image == "grey")
        depth = None
        if inputs.depth == "image":
            depth = frame.depth
        elif inputs.depth == "any":
            depth = frame.depth_at  # depth at the matched pixels, without the image
        return Observation(
            image=None if frame is None else frame.image,
            depth=depth,
            T_world_cam=T if inputs.pose else None,
        ), frame


class RolledViews:
    """A rotation.CandidateMatcher whose candidates are camera rolls, not rotated images:
    match_angles(T, angles) renders the view of the camera T @ roll(a) for each angle and
    matches it as it is (no rotated image, no cut corners), with `inner` (the controller's
    DenseCandidates or SparseCandidates)."""

    def __init__(self, inner, renderer: PosterRenderer, grey: bool):
        self.inner, self.renderer, self.grey = inner, renderer, grey
        self.selection, self.population = inner.selection, inner.population

    def match_angles(self, current, angles, current_mask=None, keep_size=True) -> dict:
        out = {}
        for a in angles:
            view = self.renderer.render(current @ roll(a), grey=self.grey).image
            out[a] = self.inner.match_angles(view, [0.0], None, keep_size)[0.0]
        return out


def compensate_by_roll(world: World, renderer: PosterRenderer, T: np.ndarray, seed: int):
    """Rotation compensation as the authors run it (vitvs_v2.py find_and_set_best_pose): roll
    the camera T by each candidate angle about its optical axis, render that view, and score
    its pairs with the controller's rotation score (geometric unless told); with "paper" (the
    authors' score) at K = ROLL_SCORING_PAIRS (the mean similarity of K pairs drawn as the
    controller draws them, from default_rng(seed), the same seed for every angle); the highest
    wins. For "paper" no fallback angles: with no usable candidate, or an exact tie, the result
    is undecided and the pose is kept (angle 0; the authors keep the initial
    pose when every angle fails, and give a tie to the first angle). Returns a
    rotation.RotationResult."""
    from ..rotation import compensate_rotation

    # the controller's --rotation-score (geometric by default; with paper: K = 48 and, as the
    # authors, no fallback angles); the other scores keep their margin rule, on rendered rolls
    config = replace(world.cfg.controller.rotation, seed=int(seed))
    if config.score == "paper":
        config = replace(config, scoring_pairs=ROLL_SCORING_PAIRS, fallback_angles=0)
    views = RolledViews(world.roll_candidates(), renderer, world.inputs.image == "grey")
    return compensate_rotation(views, T, config=config)


def run_one(world: World, run_id: int, T_start: np.ndarray, recorder=None) -> ItemResult:
    """One servoing run from T_start. The filter state and initial errors are per run.

    Rotation compensation (ServoConfig.compensates_rotation) rolls the start pose first (by the
    protocol's way, see the module docstring); then each step: observe, ctrl.step, (record),
    the twist the stop rules say to apply (protocol.StopMonitor.command), move the camera, and
    the stop rules' decision (StopMonitor.update)."""
    cfg = world.cfg
    sr = world.rules
    authors = sr.protocol == "authors"
    renderer = world.renderer
    perturb_seed = perturb_texture = wrapped = None
    if cfg.perturb and authors:
        texture, wrapped = world.authors_textures().get_detailed(run_id)
        perturb_texture = run_id + 1  # the authors' 1-based texture number
        renderer = renderer.with_texture(texture)
    elif cfg.perturb:
        from .perturb import out_of_range_fraction, perturb_float, to_uint8

        perturb_seed = strict_perturb_seed(cfg.seed, run_id)
        img, _ = perturb_float(world.texture, perturb_seed)
        wrapped = out_of_range_fraction(img)
        renderer = renderer.with_texture(to_uint8(img, cfg.perturb))
    ctrl = world.controller(run_id)
    T_goal = world.T_goal
    T = T_start.copy()
    timing = {"render": 0.0, "control_total": 0.0, "physics": 0.0, "recording": 0.0}
    stage_sums: dict[str, float] = {}
    rotation = None
    rotation_s = 0.0
    recheck = None

    def decide_rotation(T):  # per candidate: score, all pairs, margin (RotationResult.to_dict)
        if authors:
            return compensate_by_roll(world, renderer, T, item_seed(cfg.seed, run_id))
        return ctrl.compensate_rotation(renderer.render(T).rgb)

    if cfg.compensates_rotation:
        t0 = time.perf_counter()
        res = decide_rotation(T)
        # the simulator knows the truth: the roll that best undoes the start's (ideal_deg) and
        # how far the chosen turn is from it (error_deg > 45: not the nearest quarter turn)
        ideal = closest_roll_deg(T, T_goal)
        rotation = rotation_record(
            res,
            how="camera roll" if authors else "image rotation",
            ideal_deg=ideal,
            error_deg=abs(wrap_deg(res.angle_deg - ideal)),
        )
        if res.fine is not None:  # the roll left after the fine roll (--rotation-fine)
            rotation["roll_error_deg"] = abs(wrap_deg(res.roll_deg - ideal))
        T = T @ roll(res.roll_deg)
        rotation_s = time.perf_counter() - t0
        if cfg.controller.recheck.enabled:
            from ..rotation import Recheck

            recheck = Recheck(cfg.controller.recheck, cfg.controller.rotation, res)
    # authors: the initial errors of the stop rules are those of the (rolled) start, as the
    # authors take them after find_and_set_best_pose; strict: those of the sampled pose
    monitor = StopMonitor(sr, *pose_error(T if authors else T_start, T_goal))
    rolled = pose_error(T, T_goal) if rotation else None  # recorded: the authors' verdict uses it
    poses, twists, errs, npairs = [T_start, T] if rotation else [T_start], [], [], []
    tally = RefineTally() if cfg.controller.refine_mode != "none" else None
    decision = None
    for it in range(sr.max_iterations):
        t0 = time.perf_counter()
        obs, frame = world.observe(renderer, T)
        t1 = time.perf_counter()
        with np.errstate(over="ignore", invalid="ignore"):  # checked right below
            step = ctrl.step(obs)
        if not np.all(np.isfinite(step.twist)):  # gain too large: the twist overflowed
            raise _non_finite(run_id, it, cfg)
        if tally is not None:
            tally.add(step.refine_status)
        ok = usable(step, sr.min_pairs)
        for k, s in step.timings.items():
            stage_sums[k] = stage_sums.get(k, 0.0) + s
        t2 = time.perf_counter()
        if recorder is not None:
            shown = renderer.render(T) if frame.is_grey else frame  # recordings in colour
            recorder.step(it, T, shown, step)  # the pose the frame was rendered at
        t3 = time.perf_counter()
        v = monitor.command(step.twist, ok)
        if v is None:  # nothing to apply (authors: the first step failed): stop "lost"
            decision = monitor.update(it + 1, None, False, *pose_error(T, T_goal))
            break
        with np.errstate(over="ignore", invalid="ignore"):  # checked right below
            T = apply_camera_twist(T, v, cfg.dt)
        if not np.all(np.isfinite(T)):  # dt too large: the motion overflowed
            raise _non_finite(run_id, it, cfg)
        decision = monitor.update(it + 1, v, ok, *pose_error(T, T_goal))
        t4 = time.perf_counter()
        timing["render"] += t1 - t0
        timing["control_total"] += t2 - t1
        timing["physics"] += t4 - t3
        timing["recording"] += t3 - t2
        poses.append(T)
        twists.append(v)
        errs.append(step.error_norm if ok else float("nan"))
        npairs.append(len(step.correspondences))
        if decision.stop:
            break
        if recheck is not None and recheck.due(errs):
            t0 = time.perf_counter()
            res = decide_rotation(T)
            a = recheck.decide(res, errs, ideal_deg=closest_roll_deg(T, T_goal))
            if a != 0.0:
                T = T @ roll(a)
                poses[-1] = T  # the pose after this iteration: rolled
            recheck.events[-1]["seconds"] = time.perf_counter() - t0
    if recheck is not None:
        rotation["rechecks"] = recheck.record()
    # the rules stop at max_iterations (StopRules: max_iterations >= min_iterations)
    reason, converged = decision.reason, decision.converged
    poses = np.stack(poses)
    reference = pbvs_trajectory(T_start, T_goal, cfg)
    # With rotation compensation poses[1] is the rolled start (no control step yet): the control
    # steps line up with the reference from there; initial errors stay those of the sampled pose.
    m = run_metrics(poses, T_goal, reference, cfg.ape_reference, skip=1 if rotation else 0)
    m["converged"] = bool(converged)  # the protocol's verdict (strict: the same 10% test)
    iters = len(twists)
    record = ServoRunRecord(
        run=int(run_id),
        label=cfg.label,
        method=cfg.method,
        stop_reason=reason,
        iterations=iters,
        **m,
        rotation=rotation,
        perturb_seed=perturb_seed,
        perturb_texture=perturb_texture,
        perturb_wrapped_fraction=wrapped,
        time_per_iteration_ms={
            k: 1000.0 * v / max(iters, 1) for k, v in {**timing, **stage_sums}.items()
        },
        rotation_compensation_ms=1000.0 * rotation_s,
        refine=None if tally is None else tally.to_dict(),
        rolled_start_error_m=None if rolled is None else float(rolled[0]),
        rolled_start_error_deg=None if rolled is None else float(np.degrees(rolled[1])),
    )
    arrays = {
        "poses": poses,
        "twists": np.asarray(twists).reshape(-1, 6),
        "feature_error": np.asarray(errs, float),
        "pairs": np.asarray(npairs, int),
        "pbvs_poses": reference,
        "T_world_goal": T_goal,
    }
    return ItemResult(record, arrays)


def _non_finite(run_id: int, it: int, cfg: ServoConfig) -> ConfigError:
    return ConfigError(
        f"run {run_id}, iteration {it + 1}: the control law gave a non-finite camera motion "
        f"(gain {cfg.control_gain:g}, dt {cfg.dt:g}): lower the gain or dt"
    )


def start_poses(cfg: ServoConfig, n: int) -> np.ndarray:
    return benchmark_poses(n, seed=cfg.pose_seed)


@dataclass
class ServoExperiment:
    """servo-sim as a runs.Experiment: the first n_poses of the paper's initial poses."""

    scene: SceneConfig
    cfg: ServoConfig
    n_poses: int = 500
    record_every: int = 1  # recordings: log every K-th step (not compared on resume)

    record_type = ServoRunRecord
    prefix = "runs"
    config_keys = ("scene", "servo", "protocol")
    extend = "poses"

    def __post_init__(self) -> None:
        if not (1 <= self.n_poses <= 500):
            raise ConfigError(f"--poses must be 1..500, got {self.n_poses}")
        check_record_every(self.record_every)

    @property
    def label(self) -> str:
        return self.cfg.label

    def items(self) -> list[tuple[int, np.ndarray]]:
        return list(enumerate(start_poses(self.cfg, self.n_poses)))

    def build_world(self) -> World:
        return World(self.scene, self.cfg)

    def resolved_config(self) -> dict:
        return {
            "vitvs_version": __version__,
            "scene": self.scene.to_dict(),
            "servo": self.cfg.to_dict(),
            "protocol": stop_rules(self.cfg).to_dict(),
            "perturbation": self._perturbation(),
            "recording": {"record_every": self.record_every},
            "poses": {
                "n": self.n_poses,
                "seed": self.cfg.pose_seed,
                "recipe": "paper (Scherl et al. 2025)",
            },
            "conventions": {
                "poses": "4x4 T_world_cam, OpenCV camera frame (x right, y down, z forward)",
                "twists": "(vx, vy, vz, wx, wy, wz) camera frame, m and rad per iteration (dt)",
            },
        }

    def _perturbation(self) -> dict | None:
        c = self.cfg
        if not c.perturb:
            return None
        if c.protocol == "authors":
            from .perturb import AUTHORS_SEED

            return {
                "source": "the authors' generate_perturbed_models.py stream "
                "(sim/perturb.AuthorsTextures)",
                "mode": c.perturb,
                "seed": AUTHORS_SEED,
                "texture_of_run": "run + 1 (the authors' texture i for initial pose i - 1)",
            }
        return {"source": "per-run seed (sim/perturb.perturb)", "mode": c.perturb}

    def run(self, world: World, item_id: int, item, recorder=None) -> ItemResult:
        return run_one(world, item_id, item, recorder)

    def open_recorder(self, world: World, item_id: int, item, path: Path):
        from ..record import ServoRecording

        return ServoRecording(
            path,
            world.scene,
            world.texture,
            world.desired.rgb,
            world.T_goal,
            record_every=self.record_every,
        )


def run_benchmark(
    out: Path,
    scene: SceneConfig,
    cfg: ServoConfig,
    n_poses: int = 500,
    workers: int = 1,
    shard: str | None = None,
    record: str = "failed",
    overwrite: bool = False,
    progress: bool = True,
    record_every: int = 1,
) -> BatchResult:
    """Run (or resume) the benchmark into `out` (see runs.run_batch).

    Returns (all records of this shard, number of runs skipped as already done, warnings).
    """
    exp = ServoExperiment(scene, cfg, n_poses, record_every)
    return run_batch(out, exp, workers, shard, record, overwrite, progress)

"""The planar-poster servoing benchmark: one run per initial pose, logs, resume and scale-out.

A run: render the current view at the sampled pose, (vitvs only) compensate the in-plane
rotation by rolling the camera, then step the controller and move the camera by
exp(twist * dt) until it settles, diverges, loses the target or hits the iteration limit.
Metrics are against the desired pose and the ideal PBVS trajectory from the same start.

Run directory:
    config.json            resolved configuration (scene, method, parameters, seeds, version)
    runs.jsonl             one JSON line per finished run (runs-shard<i>of<n>.jsonl per shard)
    traj/run_<id>.npz      poses (N+1, 4, 4), twists (N, 6), feature error (N,), pairs (N,), pbvs
    rrd/run_<id>.rrd       Rerun recordings (--record)
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..config import StrictConfig
from ..errors import ConfigError, InputFileError
from ..geometry import apply_camera_twist, invert, make_T, pose_error
from ..ibvs import EmaFilter, IbvsConfig, clamp_twist
from .metrics import run_metrics
from .poses import benchmark_poses
from .poster import PosterRenderer
from .scene import SceneConfig

METHODS = ("vitvs", "sift", "orb", "akaze", "dvs", "pbvs")
STOP_REASONS = ("settled", "max_iterations", "lost", "diverged")


@dataclass(frozen=True)
class ServoConfig(StrictConfig):
    """Everything one benchmark run depends on (besides the scene). Defaults: the authors'."""

    config_name = "servo-sim"

    method: str = "vitvs"
    backbone: str = "dinov2_vits14"
    weights: str | None = None
    rotation_compensation: bool = True
    input_size: int = 308
    beta: int = 1
    num_pairs: int = 24
    cutoff: float = 1.0
    gain: float = 0.03
    alpha: float = 0.8
    max_velocity: float = 1.0
    dvs_gain: float = 1.0  # photometric VS runs on another scale of gain (see sim/dvs.py)
    dt: float = 1.0
    max_iterations: int = 1500
    settle_velocity: float = 1e-4
    settle_window: int = 10
    lost_window: int = 10
    divergence_factor: float = 2.0
    perturb: str | None = None  # None, "authors" or "clipped"
    seed: int = 0
    pose_seed: int = 41
    ape_reference: str = "pbvs"

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(
                f"unknown method {self.method!r}; expected one of {', '.join(METHODS)}"
            )
        if self.perturb not in (None, "authors", "clipped"):
            raise ConfigError(f"--perturb must be authors or clipped, got {self.perturb!r}")
        if self.ape_reference not in ("pbvs", "line"):
            raise ConfigError(f"ape reference must be pbvs or line, got {self.ape_reference!r}")
        for name in ("max_iterations", "settle_window", "lost_window"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.dt > 0:
            raise ConfigError(f"dt must be > 0, got {self.dt}")
        if not self.settle_velocity > 0:
            raise ConfigError(f"settle_velocity must be > 0, got {self.settle_velocity}")
        if not self.divergence_factor > 1:
            raise ConfigError(f"divergence_factor must be > 1, got {self.divergence_factor}")
        if self.pose_seed < 0:
            raise ConfigError(f"pose seed must be >= 0, got {self.pose_seed}")
        IbvsConfig(gain=self.control_gain, alpha=self.alpha, max_velocity=self.max_velocity)
        if self.weights == "random":
            raise ConfigError(
                "weights 'random' are for timing benchmarks only; servo-sim needs pretrained "
                "weights (or --backbone dense-sift)"
            )
        if self.method in ("vitvs", "sift", "orb", "akaze"):
            self.controller_config()  # validates backbone, size, beta, ...

    def controller_config(self):
        from ..controller import ViTVSConfig

        backbone = self.backbone if self.method == "vitvs" else self.method
        return ViTVSConfig(
            backbone=backbone,
            input_size=self.input_size,
            beta=self.beta,
            weights=self.weights,
            num_pairs=self.num_pairs,
            cutoff=self.cutoff,
            gain=self.gain,
            alpha=self.alpha,
            max_velocity=self.max_velocity,
            seed=self.seed,
        )

    @property
    def control_gain(self) -> float:
        """The gain the method's controller uses (also used for its PBVS reference)."""
        return self.dvs_gain if self.method == "dvs" else self.gain

    @property
    def label(self) -> str:
        """Row label: method (and backbone, rotation compensation, perturbation)."""
        s = self.method
        if self.method == "vitvs":
            s += f" [{self.backbone}]" + ("" if self.rotation_compensation else " no-rot-comp")
        return s + (f" perturbed ({self.perturb})" if self.perturb else " unperturbed")


def roll(angle_deg: float) -> np.ndarray:
    """4x4 rotation about the camera's +z (optical axis) by angle_deg."""
    a = np.deg2rad(angle_deg)
    c, s = np.cos(a), np.sin(a)
    return make_T(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.zeros(3))


def pbvs_twist(T_world_cam: np.ndarray, T_world_goal: np.ndarray, gain: float) -> np.ndarray:
    """Ideal PBVS: translation straight toward the goal and rotation theta*u, camera frame."""
    from scipy.spatial.transform import Rotation

    R = T_world_cam[:3, :3]
    v = gain * (R.T @ (T_world_goal[:3, 3] - T_world_cam[:3, 3]))
    w = gain * Rotation.from_matrix(R.T @ T_world_goal[:3, :3]).as_rotvec()
    return np.concatenate([v, w])


def pbvs_trajectory(T_start: np.ndarray, T_goal: np.ndarray, cfg: ServoConfig) -> np.ndarray:
    """Poses (N+1, 4, 4) of the ideal PBVS run with the same gain, filter, clamp and stopping."""
    ema = EmaFilter(cfg.alpha)
    T = T_start.copy()
    poses = [T]
    calm = 0
    for _ in range(cfg.max_iterations):
        v = clamp_twist(ema(pbvs_twist(T, T_goal, cfg.control_gain)), cfg.max_velocity)
        T = apply_camera_twist(T, v, cfg.dt)
        poses.append(T)
        calm = calm + 1 if np.linalg.norm(v) < cfg.settle_velocity else 0
        if calm >= cfg.settle_window:
            break
    return np.stack(poses)


class PbvsController:
    """PBVS as a controller with the step() shape of the others (needs the true pose)."""

    def __init__(self, T_goal: np.ndarray, cfg: ServoConfig):
        self.T_goal, self.cfg = T_goal, cfg
        self.ema = EmaFilter(cfg.alpha)

    def step_pose(self, T_world_cam: np.ndarray) -> np.ndarray:
        v = self.ema(pbvs_twist(T_world_cam, self.T_goal, self.cfg.control_gain))
        return clamp_twist(v, self.cfg.max_velocity)


class World:
    """Per-process state shared by all runs of one configuration: renderer, textures, backbone."""

    def __init__(self, scene: SceneConfig, cfg: ServoConfig):
        self.scene, self.cfg = scene, cfg
        self.texture = scene.load_texture()
        self.renderer = PosterRenderer(scene, self.texture)
        self.T_goal = scene.T_world_desired
        self.desired = self.renderer.render(self.T_goal)
        # The classical baselines work in grey: they get grey renders (a third of the cost).
        self.grey = cfg.method in ("sift", "orb", "akaze")
        self._controller = None
        if cfg.method in ("vitvs", "sift", "orb", "akaze"):
            from ..controller import ViTVS

            desired = self.renderer.render(self.T_goal, grey=True) if self.grey else self.desired
            self._controller = ViTVS(desired.image, scene.intrinsics, cfg.controller_config())
        elif cfg.method == "dvs":
            from .dvs import DvsConfig, PhotometricVS

            dvs = DvsConfig(gain=cfg.dvs_gain, alpha=cfg.alpha, max_velocity=cfg.max_velocity)
            self._controller = PhotometricVS(
                self.desired.rgb, self.desired.depth, scene.intrinsics, dvs
            )

    def describe(self) -> dict:
        """What the controller really runs (backbone, weights file, ...) for config.json."""
        if self._controller is None:
            return {"controller": "pbvs (ground-truth poses)"}
        return self._controller.describe_config()

    def controller(self, run_id: int = 0):
        """The controller, reset for run `run_id` (the desired view stays cached).

        Each run draws its pairs from its own stream, seeded by (seed, run id)."""
        if self._controller is not None:
            self._controller.reset(seed=run_seed(self.cfg.seed, run_id))
            return self._controller
        return PbvsController(self.T_goal, self.cfg)


def run_seed(seed: int, run_id: int) -> int:
    """A per-run seed derived from the configuration seed and the run id."""
    return int(np.random.SeedSequence([seed, run_id]).generate_state(1)[0])


@dataclass
class RunResult:
    record: dict
    arrays: dict


def run_one(world: World, run_id: int, T_start: np.ndarray, recorder=None) -> RunResult:
    """One servoing run from T_start. The filter state and initial errors are per run."""
    from .perturb import perturb

    cfg = world.cfg
    renderer = world.renderer
    perturb_seed = None
    if cfg.perturb:
        perturb_seed = run_seed(cfg.seed + 1_000_003, run_id)
        renderer = renderer.with_texture(perturb(world.texture, perturb_seed, mode=cfg.perturb))
    ctrl = world.controller(run_id)
    T_goal = world.T_goal
    t_init, _ = pose_error(T_start, T_goal)
    T = T_start.copy()
    timing = {"render": 0.0, "control_total": 0.0, "physics": 0.0, "recording": 0.0}
    stage_sums: dict[str, float] = {}
    rotation = None
    if cfg.method == "vitvs" and cfg.rotation_compensation:
        t0 = time.perf_counter()
        frame = renderer.render(T)
        res = ctrl.compensate_rotation(frame.rgb)
        rotation = {
            "angle_deg": res.angle_deg,
            "scores": {f"{a:g}": s for a, s in res.scores.items()},
        }
        T = T @ roll(res.angle_deg)
        timing["rotation_compensation"] = time.perf_counter() - t0
    poses, twists, errs, npairs = [T_start, T] if rotation else [T_start], [], [], []
    reason, calm, lost = "max_iterations", 0, 0
    for it in range(cfg.max_iterations):
        t0 = time.perf_counter()
        if cfg.method == "pbvs":
            t1 = t0
            v = ctrl.step_pose(T)
            ok, e, n = True, float("nan"), 0
            step = None
        else:
            frame = renderer.render(T, grey=world.grey)
            t1 = time.perf_counter()
            # depth only at the matched pixels (the depth image's values, without the image)
            step = ctrl.step(frame.image, frame.depth if cfg.method == "dvs" else frame.depth_at)
            v, ok = step.twist, step.ok
            e, n = (step.error_norm if ok else float("nan")), len(step.correspondences)
            for k, s in step.timings.items():
                stage_sums[k] = stage_sums.get(k, 0.0) + s
        t2 = time.perf_counter()
        if recorder is not None and step is not None:
            shown = renderer.render(T) if frame.is_grey else frame  # recordings in colour
            recorder.step(it, T, shown, step)  # the pose the frame was rendered at
        t3 = time.perf_counter()
        T = apply_camera_twist(T, v, cfg.dt)
        t4 = time.perf_counter()
        timing["render"] += t1 - t0
        timing["control_total"] += t2 - t1
        timing["physics"] += t4 - t3
        timing["recording"] += t3 - t2
        poses.append(T)
        twists.append(v)
        errs.append(e)
        npairs.append(n)
        lost = 0 if ok else lost + 1
        calm = calm + 1 if ok and np.sqrt(v @ v) < cfg.settle_velocity else 0
        if lost >= cfg.lost_window:
            reason = "lost"
            break
        if calm >= cfg.settle_window:
            reason = "settled"
            break
        if np.linalg.norm(T[:3, 3] - T_goal[:3, 3]) > cfg.divergence_factor * t_init:
            reason = "diverged"
            break
    poses = np.stack(poses)
    reference = pbvs_trajectory(T_start, T_goal, cfg)
    # With rotation compensation poses[1] is the rolled start (no control step yet): the control
    # steps line up with the reference from there; initial errors stay those of the sampled pose.
    m = run_metrics(poses, T_goal, reference, cfg.ape_reference, skip=1 if rotation else 0)
    iters = len(twists)
    record = {
        "run": int(run_id),
        "label": cfg.label,
        "method": cfg.method,
        "stop_reason": reason,
        "iterations": iters,
        **m,
        "rotation": rotation,
        "perturb_seed": perturb_seed,
        "time_per_iteration_ms": {
            k: 1000.0 * v / max(iters, 1)
            for k, v in {**timing, **stage_sums}.items()
            if k != "rotation_compensation"
        },
        "rotation_compensation_ms": 1000.0 * timing.get("rotation_compensation", 0.0),
    }
    arrays = {
        "poses": poses,
        "twists": np.asarray(twists).reshape(-1, 6),
        "feature_error": np.asarray(errs, float),
        "pairs": np.asarray(npairs, int),
        "pbvs_poses": reference,
        "T_world_goal": T_goal,
    }
    return RunResult(record, arrays)


# Run directory ------------------------------------------------------------------------------
def parse_shard(shard: str | None) -> tuple[int, int] | None:
    if shard is None:
        return None
    try:
        i, n = (int(x) for x in shard.split("/"))
    except ValueError:
        raise ConfigError(f"--shard must look like i/n (e.g. 0/4), got {shard!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise ConfigError(f"--shard {shard}: need 0 <= i < n")
    return i, n


def shard_ids(n_poses: int, shard: tuple[int, int] | None) -> list[int]:
    """Deterministic subset: run ids i, i + n, i + 2n, ... of range(n_poses)."""
    ids = list(range(n_poses))
    return ids if shard is None else ids[shard[0] :: shard[1]]


def runs_file(out: Path, shard: tuple[int, int] | None, prefix: str = "runs") -> Path:
    """`<prefix>.jsonl`, or `<prefix>-shard<i>of<n>.jsonl` for one shard of the work."""
    if shard is None:
        return out / f"{prefix}.jsonl"
    return out / f"{prefix}-shard{shard[0]}of{shard[1]}.jsonl"


def read_runs(out: Path, notes: list[str] | None = None, prefix: str = "runs") -> list[dict]:
    """All records in a directory (every shard's `<prefix>*.jsonl`). A truncated last line (a
    run killed mid-write) is skipped with a note naming the file; any other bad line is an
    error."""
    from ..io import read_jsonl

    notes = [] if notes is None else notes
    return [r for f in sorted(out.glob(f"{prefix}*.jsonl")) for _, r in read_jsonl(f, notes)]


def resolved_config(scene: SceneConfig, cfg: ServoConfig, n_poses: int) -> dict:
    return {
        "vitvs_version": __version__,
        "scene": scene.to_dict(),
        "servo": cfg.to_dict(),
        "poses": {"n": n_poses, "seed": cfg.pose_seed, "recipe": "paper (Scherl et al. 2025)"},
        "conventions": {
            "poses": "4x4 T_world_cam, OpenCV camera frame (x right, y down, z forward)",
            "twists": "(vx, vy, vz, wx, wy, wz) camera frame, m and rad per iteration (dt)",
        },
    }


def prepare_dir(
    out: Path,
    config: dict,
    overwrite: bool,
    keys: tuple[str, ...] = ("scene", "servo"),
    prefix: str = "runs",
    extend: str | None = "poses",
) -> None:
    """Create the run directory or check that it holds work of the same configuration.

    keys: the config.json sections that must match; prefix: of the log files (`<prefix>*.jsonl`)
    and of the per-item files in traj/ and rrd/; extend: a section whose "n" may grow (more
    poses asked for: the same recipe, extended). --overwrite removes all of those first.
    """
    from ..io import write_json

    cfg_file = out / "config.json"
    item = prefix.removesuffix("s")  # runs -> run_0001.npz, trials -> trial_0001.npz
    if overwrite and out.exists():
        for f in (
            list(out.glob(f"{prefix}*.jsonl"))
            + list(out.glob(f"traj/{item}_*.npz"))
            + list(out.glob(f"rrd/{item}_*.rrd"))
        ):
            f.unlink()
        if cfg_file.exists():
            cfg_file.unlink()
    if cfg_file.exists():
        try:
            old = json.loads(cfg_file.read_text())
        except json.JSONDecodeError:
            raise InputFileError(
                cfg_file, "not valid JSON; use --overwrite to start again"
            ) from None
        new = json.loads(json.dumps(config))
        for key in keys:
            if old.get(key) != new[key]:
                raise InputFileError(
                    cfg_file,
                    f"this directory holds {prefix} of another {key} configuration; "
                    "use another --out or --overwrite",
                )
        if extend is not None and new[extend]["n"] > old.get(extend, {}).get("n", 0):
            write_json(cfg_file, {**old, extend: new[extend]})
        return
    out.mkdir(parents=True, exist_ok=True)
    write_json(cfg_file, config)


def append_record(path: Path, record: dict) -> None:
    """One line per run, flushed and synced so a kill loses at most the run in progress."""
    line = json.dumps(record, default=_json_default) + "\n"
    with open(path, "a") as f:
        f.write(line)
        f.flush()
        os.fsync(f.fileno())


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def start_poses(cfg: ServoConfig, n: int) -> np.ndarray:
    return benchmark_poses(n, seed=cfg.pose_seed)


def T_cam_desired(T_world_cam: np.ndarray, T_world_goal: np.ndarray) -> np.ndarray:  # noqa: N802
    return invert(T_world_cam) @ T_world_goal


# Batch execution ----------------------------------------------------------------------------
_WORLD: World | None = None


def _set_world(world: World) -> None:
    global _WORLD
    _WORLD = world


def torch_threads() -> int:
    import torch

    return torch.get_num_threads()


def _init_worker(scene: SceneConfig, cfg: ServoConfig, threads: int | None) -> None:
    if threads is not None:
        import cv2
        import torch

        torch.set_num_threads(threads)
        cv2.setNumThreads(threads)
    _set_world(World(scene, cfg))


def _record_wanted(record: str, run_id: int) -> bool:
    """--record all|failed|none|N (N: the first N run ids)."""
    if record in ("all", "failed"):
        return True
    if record == "none":
        return False
    return run_id < int(record)


def check_record(record: str) -> str:
    if record in ("all", "failed", "none") or (record.isdigit() and int(record) >= 0):
        return record
    raise ConfigError(f"--record must be all, failed, none or a number, got {record!r}")


def _recorded_run(world: World, run_id: int, T_start: np.ndarray, path: Path) -> RunResult:
    from ..record import ServoRecording

    rec = ServoRecording(path, world.scene, world.texture, world.desired.rgb, world.T_goal)
    try:
        res = run_one(world, run_id, T_start, rec)
    except BaseException:
        rec.close(keep=False)
        raise
    rec.close(keep=True)
    return res


def _task(args) -> dict:
    """One run in a worker: run, write its trajectory and (maybe) its recording, return the record.

    With --record failed the converged majority pays nothing for recording (record_or_replay).
    """
    run_id, T_start, out, record = args
    world = _WORLD
    rrd = out / "rrd" / f"run_{run_id:04d}.rrd"
    res = record_or_replay(
        record,
        run_id,
        lambda: run_one(world, run_id, T_start),
        lambda: _recorded_run(world, run_id, T_start, rrd),
        ok_key="converged",
        enabled=world.cfg.method != "pbvs",
    )
    save_arrays(out / "traj" / f"run_{run_id:04d}.npz", res.arrays)
    return res.record


def record_or_replay(record: str, item_id: int, run, recorded_run, ok_key: str, enabled=True):
    """Run one item (a servo run, a grasp trial) and record it as --record asks.

    run(): the item without a recorder; recorded_run(): the same item with one. With
    --record failed the item runs unrecorded and, only if record[ok_key] is false, once more
    with the recorder: items are deterministic (seeded), so the replay is the same item.
    """
    wanted = enabled and _record_wanted(record, item_id)
    if wanted and record != "failed":
        return recorded_run()
    res = run()
    if wanted and not res.record[ok_key]:
        again = recorded_run()
        if again.record["iterations"] != res.record["iterations"]:
            res.record["recording_note"] = "the recorded replay differs from the logged item"
    return res


def save_arrays(path: Path, arrays: dict) -> Path:
    """Write arrays to a compressed .npz atomically."""
    from ..io import atomic_path

    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)
    return path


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
) -> tuple[list[dict], int, list[str]]:
    """Run (or resume) the benchmark into `out`.

    Returns (all records of this shard, number of runs skipped as already done, warnings).
    """
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    out = Path(out)
    check_record(record)
    sh = parse_shard(shard)
    if not (1 <= n_poses <= 500):
        raise ConfigError(f"--poses must be 1..500, got {n_poses}")
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    poses = start_poses(cfg, n_poses)
    # Build the world here first: bad weights or an unreadable poster fail now, before the run
    # directory exists and before any worker starts (a Pool whose initializer raises restarts
    # its workers forever). With one worker this world does the runs.
    world = World(scene, cfg)
    config = resolved_config(scene, cfg, n_poses)
    config["controller"] = world.describe()
    config["threads"] = {"torch": 1 if workers > 1 else torch_threads(), "workers": workers}
    prepare_dir(out, config, overwrite)
    rfile = runs_file(out, sh)
    notes: list[str] = []
    done = {r["run"]: r for r in read_runs(out, notes)}
    _truncate_partial_line(rfile)
    todo = [i for i in shard_ids(n_poses, sh) if i not in done]
    skipped = len(shard_ids(n_poses, sh)) - len(todo)
    tasks = [(i, poses[i], out, record) for i in todo]
    records = [done[i] for i in shard_ids(n_poses, sh) if i in done]

    columns = [
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("converged {task.fields[rate]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    ]
    with Progress(*columns, disable=not progress, transient=False) as bar:
        task = bar.add_task(cfg.label, total=len(tasks), rate="-")

        def finished(rec: dict) -> None:
            append_record(rfile, rec)
            records.append(rec)
            n_conv = sum(r["converged"] for r in records)
            bar.update(task, advance=1, rate=f"{100 * n_conv / len(records):.1f}%")

        if workers == 1 or len(tasks) <= 1:
            _set_world(world)
            for t in tasks:
                finished(_task(t))
        else:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            with ctx.Pool(workers, initializer=_init_worker, initargs=(scene, cfg, 1)) as pool:
                for rec in pool.imap_unordered(_task, tasks):
                    finished(rec)
    records.sort(key=lambda r: r["run"])
    return records, skipped, notes


def _truncate_partial_line(path: Path) -> None:
    """A run killed mid-write leaves a line without its newline: drop it before appending."""
    if not path.exists():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        path.write_bytes(data[: data.rfind(b"\n") + 1])

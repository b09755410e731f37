"""grasp-sim runs: every trial of a scene as a runs.Experiment (resumable, sharded, workers).

Run directory (see vitvs_cli/runs.py):
    config.json              "scene" (the recipe: every section and category definition, not
                             which instances or how many repeats), "grasp_sim", "objects",
                             "trials" (n, seed and the instances asked for; may grow),
                             "controller", ...
    trials.jsonl             one records.GraspTrialRecord per line (trials-shard<i>of<n>.jsonl)
    traj/trial_<id>.npz      camera poses, ideal pose, twists, feature error, pairs, joints
    rrd/trial_<id>.rrd       Rerun recordings (--record all|failed|none|N)
Each worker process builds its Session (world, controllers, desired views) once.
Trials are pure functions of (scene recipe, instance, repeat index, seed) with stable ids
(trial.trial_id), so a directory grows: running it again with more --trials, more --instances
or other --categories of the same scene file runs only the new trials. A run of another
recipe, grasp_sim configuration or controller is refused, naming the first setting that
differs. --record-every (rerun logging density) is not part of the compared configuration.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ... import __version__
from ...errors import ConfigError
from ...records import GraspTrialRecord
from ...runs import BatchResult, ItemResult, check_record_every, log_file, read_records, run_batch
from ...summary import table2
from .objects import GENERATOR_VERSION, fingerprint
from .scene import GraspScene
from .trial import GraspConfig, Session, TrialSpec, run_trial, trial_plan


def scene_recipe(scene: GraspScene) -> dict:
    """The scene as compared on resume: every section and category definition, without the
    categories' instances and repeat counts (trials of other instances leave the rest alone)."""
    d = scene.to_dict()
    d.pop("source", None)
    for c in d["categories"]:
        c.pop("instances")
        c.pop("trials")
    return d


def trials_file(out: Path, shard: tuple[int, int] | None) -> Path:
    return log_file(out, shard, prefix="trials")


def read_trials(out: Path, notes: list[str] | None = None) -> list[dict]:
    """All trial records in a directory (every shard); see runs.read_records."""
    return read_records(Path(out), notes, prefix="trials")


@dataclass
class GraspExperiment:
    """grasp-sim as a runs.Experiment: the scene's trial plan."""

    scene: GraspScene
    cfg: GraspConfig
    #: the scene the selection came from (GraspScene.select / with_trials); what a directory
    #: compares on resume, without instances and repeat counts (default: scene)
    recipe: GraspScene | None = None
    record_every: int = 1

    record_type = GraspTrialRecord
    prefix = "trials"
    config_keys = ("scene", "grasp_sim", "objects")
    extend = "trials"

    def __post_init__(self) -> None:
        if not trial_plan(self.scene):
            raise ConfigError("no trials to run (every instance has 0 trials)")
        check_record_every(self.record_every)

    @property
    def label(self) -> str:
        return f"{self.scene.kind} [{self.cfg.backbone}]"

    def items(self) -> list[tuple[int, TrialSpec]]:
        return [(s.trial, s) for s in trial_plan(self.scene)]

    def build_world(self) -> Session:
        return Session(self.scene, self.cfg)

    def resolved_config(self) -> dict:
        return {
            "vitvs_version": __version__,
            "scene": scene_recipe(self.recipe or self.scene),
            "grasp_sim": self.cfg.to_dict(),
            "objects": {"generator_version": GENERATOR_VERSION, "fingerprint": fingerprint()},
            "trials": {
                "n": len(trial_plan(self.scene)),
                "seed": self.cfg.seed,
                "instances": {
                    i: n
                    for c in self.scene.categories
                    for i, n in zip(c.instances, c.trials, strict=True)
                },
            },
            "conventions": {
                "world": "z up, table surface z = 0; poses 4x4 T_world_x",
                "camera": "OpenCV frame (x right, y down, z forward)",
                "twists": "(vx, vy, vz, wx, wy, wz) camera frame, m/s and rad/s, held "
                "control.period_s",
            },
        }

    def run(self, world: Session, item_id: int, item: TrialSpec, recorder=None) -> ItemResult:
        res = run_trial(world, item, recorder)
        if recorder is not None:
            recorder.finish(res.record.to_dict(), res.arrays)
        return res

    def open_recorder(self, world: Session, item_id: int, item: TrialSpec, path: Path):
        from ...record import GraspRecording

        des = world.desired[item.category]
        return GraspRecording(
            path, world.scene, des.frame.rgb, des.mask, item, record_every=self.record_every
        )


def run_trials(
    out: Path,
    scene: GraspScene,
    cfg: GraspConfig,
    workers: int = 1,
    shard: str | None = None,
    record: str = "failed",
    overwrite: bool = False,
    progress: bool = True,
    threads: int | None = 1,
    recipe: GraspScene | None = None,
    record_every: int = 1,
) -> BatchResult:
    """Run (or resume) every trial of the scene into `out` (see runs.run_batch).

    Returns (records of this shard, number of trials skipped as already done, warnings).
    threads: torch/OpenCV threads of this process (None: leave them); worker processes use 1.
    recipe: the scene before --categories/--instances/--trials (see GraspExperiment);
    record_every: log every K-th servo step to the recordings.
    One is the default: the dense-sift grid and the matching are small, and with pybullet in
    the same loop extra OpenMP threads only contend (5x slower steps measured on 2 cores).
    """
    exp = GraspExperiment(scene, cfg, recipe, record_every)
    return run_batch(out, exp, workers, shard, record, overwrite, progress, threads)


# Table II -----------------------------------------------------------------------------------
def format_table(records: list[dict]) -> str:
    """grasp-sim's end-of-run print: Table II as `vitvs report` writes it (summary.table2's
    markdown), then, where grasps were executed, the median fingertip error, tilt and wall time."""
    if not records:
        return "no trials"
    lines = [table2(records)["md"]]
    done = [r for r in records if (r.get("grasp") or {}).get("tcp_error_mm") is not None]
    if done:
        med = np.median
        lines.append("")
        lines.append(
            f"grasps executed: {len(done)}/{len(records)}; median at the fingertips "
            f"{med([r['grasp']['tcp_error_mm'] for r in done]):.1f} mm, tilt "
            f"{med([r['grasp']['tilt_deg'] for r in done]):.1f} deg; median wall time a trial "
            f"{med([r['wall_time_s'] for r in records]):.1f} s"
        )
    return "\n".join(lines)

"""grasp-sim benchmark: success table and time per servo iteration by stage (not a test).

    .venv/bin/python commands/bench_grasp.py [--backbone dense-sift] [--trials N]
        [--box-trials N] [--workers 1] [--out runs/bench_grasp] [--renderer auto]
        [--masks depth,segmentation,none] [--instances mug,car_red,shoe_red] [--refine MODE]
        [--rotation-fine]

Runs `vitvs grasp-sim` (one process per mask and task) for the grasping scene (every category;
reference = same-instance trials, and the unseen instances) and the box-lifting scene into
<out>/<mask>/grasp and <out>/<mask>/box (resumable: running again reuses finished trials, and
more --trials or --instances only run the new ones), then prints, per mask mode, the Table
II-shaped success table, the wall time of each process and, per task, the median time per
iteration of each
stage: render (pybullet camera), features (preprocess + backbone + binning), matching,
refine (with --refine MODE other than none, the paper's method and this script's default: the
refine mode's stage, not in matching),
control (IBVS), physics (joint velocities + simulation for one control period). Results are
labelled with the backbone that produced them: dense-sift is the offline stand-in, not DINOv2.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

from vitvs_cli.sim.grasp.run import format_table, read_trials
from vitvs_cli.sim.grasp.trial import REFINE_STAGE, STAGES


def stage_table(records: list[dict]) -> str:
    refined = any(REFINE_STAGE in r["time_per_iteration_ms"] for r in records)
    stages = STAGES + (REFINE_STAGE,) if refined else STAGES  # refine: part of the controller
    rows = [f"{'task':6s} {'trials':>6s} " + " ".join(f"{s:>10s}" for s in stages) + "  (ms/it)"]
    for task in ("grasp", "box"):
        rs = [r for r in records if r["task"] == task and r["iterations"] > 0]
        if not rs:
            continue
        ms = [r["time_per_iteration_ms"] for r in rs]
        med = {s: statistics.median(m.get(s, 0.0) for m in ms) for s in stages}
        rows.append(f"{task:6s} {len(rs):6d} " + " ".join(f"{med[s]:10.1f}" for s in stages))
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--backbone", default="dense-sift")
    ap.add_argument("--weights", default=None)
    ap.add_argument("--trials", type=int, default=None, help="per grasp instance (scene: 5)")
    ap.add_argument("--box-trials", type=int, default=None, help="per box instance")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--renderer", default="auto")
    ap.add_argument("--masks", default="depth,segmentation,none", help="comma-separated")
    ap.add_argument("--instances", default=None, help="grasp instances (default: all)")
    ap.add_argument("--out", type=Path, default=Path("runs/bench_grasp"))
    ap.add_argument("--tasks", default="grasp,box")
    ap.add_argument(
        "--refine", default="none", help="grasp-sim --refine MODE (default none: the paper's)"
    )
    ap.add_argument(
        "--rotation-fine",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="grasp-sim --rotation-fine (default off: the paper's quarter turns)",
    )
    a = ap.parse_args()
    summary = []
    for mask in a.masks.split(","):
        summary.append(run_mask(a, mask))
    for mask, records, walls in summary:
        print(f"\n== --mask {mask}: " + ", ".join(f"{t} {w:.0f} s wall" for t, w in walls))
        print(format_table(records))
        print()
        print(stage_table(records))


def run_mask(a, mask: str) -> tuple[str, list[dict], list[tuple[str, float]]]:
    records, walls = [], []
    for task in a.tasks.split(","):
        # one process per task: one pybullet world (and EGL client) per process
        cmd = [
            sys.executable,
            "-m",
            "vitvs_cli",
            "grasp-sim",
            "--task",
            task,
            "-o",
            str(a.out / mask / task),
        ]
        cmd += ["--backbone", a.backbone, "--mask", mask, "--renderer", a.renderer]
        cmd += ["--workers", str(a.workers), "--refine", a.refine]
        cmd += ["--rotation-fine" if a.rotation_fine else "--no-rotation-fine"]
        n = a.trials if task == "grasp" else a.box_trials
        if n is not None:
            cmd += ["--trials", str(n)]
        if a.weights:
            cmd += ["--weights", a.weights]
        if a.instances and task == "grasp":
            cmd += ["--instances", a.instances]
        print("$", " ".join(cmd), flush=True)
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True)
        walls.append((task, time.perf_counter() - t0))
        records += read_trials(a.out / mask / task)
    renderers = sorted({r["renderer"] for r in records})
    print(f"backbone: {a.backbone} (labelled; dense-sift is not DINOv2), renderer: {renderers}")
    return mask, records, walls


if __name__ == "__main__":
    main()

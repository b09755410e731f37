"""Judge servo-sim rows with the ruler of the authors' ViT-VS script (an analysis, not a test).

    PYTHONPATH=. .venv/bin/python commands/first_run_ruler.py RUN_DIR [RUN_DIR ...]

The authors' `vitvs_v2.py` keeps one controller for all samples and sets its initial errors only
while they are None (lines 236-237, 729-733): every run's 10% test (and its 2x divergence
test) is against the start errors of the FIRST sample, after its rotation compensation. Their
`ibvs_standard.py` (SIFT/ORB/AKAZE) sets them per run, as servo-sim does for every method.
This script re-judges each run of a vitvs row against run 0's (rolled) start errors:
converged = end translation < 10% and end rotation < 10% of run 0's, at the stops where the
authors judge (the velocity-trend stop and the cap); a run servo-sim stopped as "diverged"
(its own 2x or 5x bound) before the cap would have gone on under the first run's bound, so
its re-judgement is not exact: such runs are counted apart. Rows capped at 300 iterations
(where ViT-VS's divergence test first applies) have none.

Run 0's rolled start errors come from its record (`rolled_start_error_m/_deg`, written since
2026-12-21) or, for older records, from the benchmark's start pose (`--pose-seed`) rolled by
the recorded turn (`rotation.roll_deg`, else `rotation.angle_deg`). Prints a markdown table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from vitvs_cli.errors import VitvsError
from vitvs_cli.geometry import pose_error, roll
from vitvs_cli.report.inputs import find_logs, read_run_dir
from vitvs_cli.sim.poses import benchmark_poses
from vitvs_cli.sim.scene import SceneConfig

#: the stops at which the authors' scripts give a verdict
JUDGED_STOPS = ("settled", "max_iterations")


def first_run_start(config: dict, run0: dict) -> tuple[float, float]:
    """(translation m, rotation deg) of run 0's start after its rotation compensation."""
    if run0.get("rolled_start_error_m") is not None:
        return float(run0["rolled_start_error_m"]), float(run0["rolled_start_error_deg"])
    rot = run0.get("rotation") or {}
    if not rot:  # no rotation compensation: the sampled pose is the start
        return float(run0["initial_error_m"]), float(run0["initial_error_deg"])
    angle = rot.get("roll_deg", rot.get("angle_deg", 0.0))
    keys = ("poster_z_m", "desired_height_m")  # all the desired pose depends on
    T_goal = SceneConfig(**{k: config["scene"][k] for k in keys}).T_world_desired
    T = benchmark_poses(1, seed=config["servo"]["pose_seed"])[0] @ roll(angle)
    t, r = pose_error(T, T_goal)
    return float(t), float(np.degrees(r))


def judge(config: dict, records: list[dict]) -> dict:
    """Per-run and first-run verdicts of one row's records."""
    run0 = next((r for r in records if r["run"] == 0), None)
    if run0 is None:
        raise VitvsError("no run 0 among the records: the first run's start is not known")
    t0, r0 = first_run_start(config, run0)
    cap = config["servo"]["max_iterations"]
    first = inexact = 0
    for r in records:
        if r["stop_reason"] == "diverged" and r["iterations"] < cap:
            inexact += 1
            continue
        first += bool(
            r["stop_reason"] in JUDGED_STOPS
            and r["end_error_mm"] < 100.0 * t0  # 10% of t0 (m) in mm
            and r["end_error_deg"] < 0.1 * r0
        )
    return {
        "runs": len(records),
        "per_run": sum(bool(r["converged"]) for r in records),
        "first_run": first,
        "inexact": inexact,
        "bound_mm": 100.0 * t0,
        "bound_deg": 0.1 * r0,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dirs", nargs="+", type=Path, help="servo-sim run directories (searched)")
    args = ap.parse_args(argv)
    try:
        found = find_logs(args.dirs)
        rows = []
        for d in found.run_dirs:
            rd = read_run_dir(d, [])
            servo = rd.config["servo"]
            if servo.get("method") != "vitvs" or servo.get("protocol") != "authors":
                # ibvs_standard.py judges per run; strict has other stops
                print(f"first_run_ruler: {d}: not a vitvs row of --protocol authors; skipped",
                      file=sys.stderr)  # fmt: skip
                continue
            rows.append((d, judge(rd.config, rd.records)))
    except VitvsError as e:
        print(f"first_run_ruler: {e}", file=sys.stderr)
        return 2
    print(
        "| row | runs | converged, per run | converged, run 0's start | bounds (10% of run "
        "0's start) | stopped by their own divergence bound (not re-judged) |"
    )
    print("|---|---|---|---|---|---|")
    for d, j in rows:
        print(
            f"| {d} | {j['runs']} | {j['per_run']} | {j['first_run']} | "
            f"{j['bound_mm']:.1f} mm, {j['bound_deg']:.2f} deg | {j['inexact']} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

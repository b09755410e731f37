"""Judge servo-sim rows with the ruler of the authors' ViT-VS script (an analysis, not a test).

    PYTHONPATH=. .venv/bin/python commands/first_run_ruler.py RUN_DIR [RUN_DIR ...]

The authors' `vitvs_v2.py` keeps one controller for all samples and sets its initial errors only
while they are None (lines 236-237, 729-733): every run's 10% test (and its 2x divergence
test) is against the start errors of the FIRST sample, after its rotation compensation. Their
`ibvs_standard.py` (SIFT/ORB/AKAZE) sets them per run, as servo-sim does for every method.
This script re-judges each run of a vitvs row against run 0's (rolled) start errors:
converged = end translation < 10% and end rotation < 10% of run 0's, at the stops where the
authors judge (the velocity-trend stop and the cap; a run servo-sim stopped at the cap by its
own divergence bound is judged as at the cap); a run servo-sim stopped as "diverged" before
the cap would have gone on under the first run's bound, so its re-judgement is not exact:
such runs are counted apart. Rows capped at 300 iterations (where ViT-VS's divergence test
first applies) have none. A run number read twice counts once; a directory without run 0 (a
shard, a partial row) is skipped, saying so.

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


def judge(config: dict, records: list[dict]) -> dict | None:
    """Per-run and first-run verdicts of one row's records (a run number read twice counts
    once, as first read, as `report` counts it); None without run 0."""
    runs: dict[int, dict] = {}
    for r in records:
        runs.setdefault(r["run"], r)
    if 0 not in runs:
        return None
    t0, r0 = first_run_start(config, runs[0])
    cap = config["servo"]["max_iterations"]
    first = inexact = 0
    for r in runs.values():
        stop = r["stop_reason"]
        if stop == "diverged" and r["iterations"] < cap:
            inexact += 1  # their bound (2x run 0's start) might have let it go on
            continue
        # at the cap servo-sim checks its own divergence bound first: judged as at the cap
        # (within 10% of run 0's start it is inside their 2x bound too)
        judged = stop in JUDGED_STOPS or stop == "diverged"
        end_mm, end_deg = r.get("end_error_mm"), r.get("end_error_deg")
        first += bool(
            judged
            and end_mm is not None
            and end_deg is not None
            and end_mm < 100.0 * t0  # 10% of t0 (m) in mm
            and end_deg < 0.1 * r0
        )
    return {
        "runs": len(runs),
        "per_run": sum(bool(r["converged"]) for r in runs.values()),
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
            j = judge(rd.config, rd.records)
            if j is None:  # a shard or a partial row without run 0
                print(
                    f"first_run_ruler: {d}: no run 0, so no first start; skipped", file=sys.stderr
                )
                continue
            rows.append((d, j))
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

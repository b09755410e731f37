"""`vitvs report` from small hand-made logs: known-answer tables, plots, merging, bad input."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from vitvs_cli.cli import main
from vitvs_cli.errors import InputFileError
from vitvs_cli.geometry import make_T
from vitvs_cli.records import GraspTrialRecord, ServoRunRecord
from vitvs_cli.report import (
    PAPER_TABLE1,
    find_logs,
    frame_rate_tables,
    grasp_precision_table,
    group_runs,
    outcomes_table,
    paired_table,
    precision_table,
    read_run_dir,
    read_timings,
    read_trials,
    table1,
    table1_vs_paper,
    table2,
    write_report,
)
from vitvs_cli.sim.scene import R_WORLD_DOWN, SceneConfig
from vitvs_cli.sim.servo_run import ServoConfig

SCENE = SceneConfig().to_dict()
GOLDEN_GRASP = Path(__file__).parent / "data" / "golden" / "grasp_dense_sift.jsonl"
T_GOAL = make_T(R_WORLD_DOWN, np.array([0.0, 0.0, 0.61]))


def record(run, converged, end_mm, end_deg, ape_cm, ape_deg, ratio, iters, init_deg=60.0, cfg=None):
    cfg = cfg or ServoConfig(method="orb")
    return {
        "run": run,
        "label": cfg.label,
        "method": cfg.method,
        "stop_reason": "settled" if converged else "diverged",
        "iterations": iters,
        "initial_error_m": 0.5,
        "initial_error_deg": init_deg,
        "end_error_mm": end_mm,
        "end_error_deg": end_deg,
        "converged": converged,
        "path_length_m": 0.5 * ratio,
        "ape_cm": ape_cm,
        "ape_deg": ape_deg,
        "length_ratio": ratio,
        "rotation": None,
        "perturb_seed": None,
        "time_per_iteration_ms": {"render": 2.0, "control_total": 5.0 + run, "physics": 0.1},
        "rotation_compensation_ms": 0.0,
    }


# Hand-made runs of one configuration: (converged, end mm, end deg, APE cm, APE deg, ratio, it)
ROWS = [
    (True, 1.0, 0.10, 2.0, 1.0, 1.2, 100),
    (True, 3.0, 0.30, 4.0, 2.0, 1.4, 120),
    (False, 900.0, 90.0, 50.0, 40.0, 3.0, 1500),
    (True, 2.0, 0.20, 3.0, 3.0, 1.6, 110),
]


def make_records(cfg, rows=ROWS, init_deg=None):
    return [
        record(i, *r, init_deg=60.0 if init_deg is None else init_deg[i], cfg=cfg)
        for i, r in enumerate(rows)
    ]


def traj_arrays(n=12, seed=0):
    """A straight approach to the goal: poses (n+1, 4, 4), feature error (n,)."""
    rng = np.random.default_rng(seed)
    start = T_GOAL.copy()
    start[:3, 3] += rng.uniform(-0.2, 0.2, 3)
    s = np.linspace(0.0, 1.0, n + 1)
    poses = np.repeat(T_GOAL[None], n + 1, axis=0)
    poses[:, :3, 3] = (1 - s)[:, None] * start[:3, 3] + s[:, None] * T_GOAL[:3, 3]
    return {
        "poses": poses,
        "twists": np.zeros((n, 6)),
        "feature_error": np.geomspace(1.0, 1e-3, n),
        "pairs": np.full(n, 24),
        "pbvs_poses": poses,
        "T_world_goal": T_GOAL,
    }


def make_run_dir(path, cfg, records, shards=None, traj=True, tail=""):
    """A servo-sim run directory as run_benchmark writes it (shards: n => runs-shard<i>of<n>)."""
    path.mkdir(parents=True, exist_ok=True)
    config = {"vitvs_version": "0.1.0", "scene": SCENE, "servo": cfg.to_dict(), "poses": {}}
    (path / "config.json").write_text(json.dumps(config))
    if shards is None:
        files = {path / "runs.jsonl": records}
    else:
        files = {
            path / f"runs-shard{i}of{shards}.jsonl": [r for r in records if r["run"] % shards == i]
            for i in range(shards)
        }
    for f, recs in files.items():
        f.write_text("".join(json.dumps(r) + "\n" for r in recs))
    if tail:
        with open(next(iter(files)), "a") as fh:
            fh.write(tail)
    if traj:
        (path / "traj").mkdir(exist_ok=True)
        for r in records:
            np.savez_compressed(
                path / "traj" / f"run_{r['run']:04d}.npz", **traj_arrays(seed=r["run"])
            )
    return path


def groups_of(*paths):
    notes = []
    found = find_logs(list(paths))
    return group_runs([read_run_dir(p, notes) for p in found.run_dirs], notes), notes


def csv_rows(text):
    return list(csv.DictReader(io.StringIO(text)))


def run_cli(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    out = capsys.readouterr()
    return e.value.code, out.out, out.err


def assert_one_line_error(code, err, *needles):
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vitvs: error: "), err
    for n in needles:
        assert n in lines[0], (n, err)


# Table I ------------------------------------------------------------------------------------
def test_table1_equals_hand_computed_means_and_stds(tmp_path):
    orb, orb_p = ServoConfig(method="orb"), ServoConfig(method="orb", perturb="authors")
    make_run_dir(tmp_path / "a", orb, make_records(orb))
    rows_p = [(True, 5.0, 0.5, 6.0, 2.5, 2.0, 200), (False, 1e3, 100.0, 80.0, 60.0, 5.0, 50)]
    make_run_dir(tmp_path / "b", orb_p, make_records(orb_p, rows_p))
    groups, _ = groups_of(tmp_path)
    t = table1(groups, with_paper=False)
    rows = {r["label"]: r for r in csv_rows(t["csv"])}
    assert list(rows) == [
        "orb unperturbed [authors, bilinear]",
        "orb perturbed (authors) [authors, bilinear]",
    ]

    conv = np.array([r for r in ROWS if r[0]], dtype=object)
    r = rows["orb unperturbed [authors, bilinear]"]
    assert (int(r["runs"]), int(r["converged"])) == (4, 3)
    assert float(r["convergence_pct"]) == pytest.approx(75.0)
    for col, key in enumerate(("end_error_mm", "end_error_deg", "ape_cm", "ape_deg")):
        xs = conv[:, col + 1].astype(float)
        assert float(r[f"{key}_mean"]) == pytest.approx(xs.mean(), rel=1e-5)
        assert float(r[f"{key}_std"]) == pytest.approx(xs.std(), rel=1e-5)  # population std
    # by hand: ratios 1.2, 1.4, 1.6 -> mean 1.4, std sqrt(0.08/3)
    assert float(r["length_ratio_mean"]) == pytest.approx(1.4)
    assert float(r["length_ratio_std"]) == pytest.approx(np.sqrt(0.08 / 3), rel=1e-5)
    assert float(r["end_error_mm_mean"]) == pytest.approx(2.0)
    p = rows["orb perturbed (authors) [authors, bilinear]"]
    assert float(p["convergence_pct"]) == pytest.approx(50.0)
    assert float(p["end_error_mm_mean"]) == pytest.approx(5.0)
    assert p["end_error_mm_std"] == ""  # one converged run: no spread measured
    # markdown and LaTeX show the same numbers, with n
    assert "| orb unperturbed [authors, bilinear] | 4 (3 conv.) | 75.0% | 2.00 ± 0.82 |" in t["md"]
    assert "orb unperturbed [authors, bilinear] & 4 & 75.0 & 3 & $2.00 \\pm 0.82$" in t["tex"]


def test_a_row_with_one_converged_run_shows_its_values_without_a_spread(tmp_path):
    # the population std of one value is 0: "5.00 ± 0.00" would read as a measured spread
    orb_p = ServoConfig(method="orb", perturb="authors")
    rows_p = [(True, 5.0, 0.5, 6.0, 2.5, 2.0, 200), (False, 1e3, 100.0, 80.0, 60.0, 5.0, 50)]
    make_run_dir(tmp_path / "b", orb_p, make_records(orb_p, rows_p))
    groups, _ = groups_of(tmp_path)
    t = table1(groups, with_paper=False)
    assert "| 2 (1 conv.) | 50.0% | 5.00 | 0.500 | 6.00 | 2.50 | 2.000 | 200 |" in t["md"]
    assert "& 2 & 50.0 & 1 & $5.00$ & $0.500$" in t["tex"]
    prec = precision_table(groups)
    assert "| 1/2 | 0 | 5.00 | 0.500 | 6.0 | 2.00 | 1 |" in prec["md"]
    assert csv_rows(prec["csv"])[0]["end_error_mm_std"] == ""
    vs = table1_vs_paper(groups, t["summaries"])
    assert "5.00 / - / -" in vs["md"] and "± 0.00" not in vs["md"]
    # two converged runs get their spread again, but not a column that only one of them has
    recs = make_records(orb_p, [rows_p[0], (True, 7.0, 0.7, 6.0, 2.5, 2.0, 200)])
    recs[1].update(ape_cm=None, ape_deg=None, length_ratio=None)
    make_run_dir(tmp_path / "b", orb_p, recs)
    groups, _ = groups_of(tmp_path)
    md = table1(groups, with_paper=False)["md"]
    assert "| 2 (2 conv.) | 100.0% | 6.00 ± 1.00 | 0.600 ± 0.100 | 6.00 | 2.50 | 2.000 |" in md
    assert "| 6.0 | 2.00 |" in precision_table(groups)["md"]  # APE cm, length ratio: one value


def test_paper_comparison_takes_the_lowest_errors_where_the_records_have_them(tmp_path):
    # the authors' eval_conv_pose.py reports the lowest errors of the converged runs
    orb_p = ServoConfig(method="orb", perturb="authors")
    rows = [(True, 5.0, 0.5, 6.0, 2.5, 2.0, 200), (True, 7.0, 0.7, 6.0, 2.5, 2.0, 200)]
    recs = make_records(orb_p, rows)
    recs[0].update(lowest_error_mm=4.0, lowest_error_deg=0.4)
    recs[1].update(lowest_error_mm=6.0, lowest_error_deg=0.2)
    make_run_dir(tmp_path / "low", orb_p, recs)
    groups, _ = groups_of(tmp_path)
    vs = table1_vs_paper(groups, table1(groups, with_paper=False)["summaries"])
    line = next(x for x in vs["md"].splitlines() if x.startswith("| orb perturbed"))
    assert "| 5.00 ± 1.00 / - / - | 0.30 ± 0.10 / - / - |" in line and "final one" not in line
    assert csv_rows(vs["csv"])[0]["end_error_is"] == "lowest"
    recs[1].pop("lowest_error_mm")  # one converged run without: the final errors stand
    make_run_dir(tmp_path / "low", orb_p, recs)
    groups, _ = groups_of(tmp_path)
    vs = table1_vs_paper(groups, table1(groups, with_paper=False)["summaries"])
    assert "| 6.00 ± 1.00 / - / - | 0.60 ± 0.10 / - / - |" in vs["md"]
    assert "(our end error: the final one)" in vs["md"]
    assert csv_rows(vs["csv"])[0]["end_error_is"] == "final"


def test_precision_table_gives_medians_the_target_and_the_cost_of_refinement(tmp_path):
    kw = {
        "method": "vitvs",
        "backbone": "dense-sift",
        "rotation_fine": False,
        "rotation_score": "paper",
    }
    coarse, fine = ServoConfig(**kw, refine="none"), ServoConfig(**kw, refine="local")
    make_run_dir(tmp_path / "coarse", coarse, make_records(coarse))
    recs = make_records(fine)  # the same rows, a refine stage of 2 ms and 2 ms more control
    for r in recs:
        t = r["time_per_iteration_ms"]
        t.update(refine=2.0, features=3.0, matching=1.0, control=0.5)
        t["control_total"] += 2.0
    make_run_dir(tmp_path / "fine", fine, recs)
    groups, _ = groups_of(tmp_path)
    t = precision_table(groups)
    rows = {r["label"]: r for r in csv_rows(t["csv"])}
    c = rows["vitvs [dense-sift] unperturbed [authors, bilinear]"]
    f = rows["vitvs [dense-sift] refine local unperturbed [authors, bilinear]"]
    # converged: 1.0 / 3.0 / 2.0 mm at 0.10 / 0.30 / 0.20 deg -> median 2.0; within 2 mm and
    # 0.2 deg: runs 0 and 3 (the bounds count); length ratio 1.2 / 1.4 / 1.6: two above 1.3
    assert (int(c["converged"]), int(c["in_target"]), int(c["long_paths"])) == (3, 2, 2)
    assert float(c["end_error_mm_median"]) == pytest.approx(2.0)
    assert float(c["end_error_mm_mean"]) == pytest.approx(2.0)
    assert float(c["end_error_mm_std"]) == pytest.approx(np.sqrt(2 / 3))
    assert float(c["length_ratio_median"]) == pytest.approx(1.4)
    # controller: control_total 5 + run over runs 0..3 -> median 6.5; refined 8.5
    assert float(c["controller_ms"]) == pytest.approx(6.5) and float(c["refine_ms"]) == 0.0
    assert float(f["controller_ms"]) == pytest.approx(8.5) and float(f["refine_ms"]) == 2.0
    assert float(f["cost"]) == pytest.approx(8.5 / 6.5, rel=1e-5)
    assert c["cost"] == "" and c["own_cost"] == ""  # no refinement: nothing to compare with
    assert int(f["cost_runs"]) == 4
    # own cost: each run's controller time over it less the 2 ms refine stage, (7 + run) /
    # (5 + run) for runs 0..3 -> median of 1.40, 1.33, 1.29, 1.25
    own = float(np.median([(7 + k) / (5 + k) for k in range(4)]))
    assert float(f["own_cost"]) == pytest.approx(own, rel=1e-5)
    assert "| 3/4 | 2 | 2.00 / 2.00 ± 0.82 |" in t["md"]
    assert f"| 1.31x (4 runs) | {own:.2f}x |" in t["md"]


def test_precision_cost_compares_the_runs_both_rows_have(tmp_path):
    """A coarse row of other starts (another sitting, a longer row) is not the basis: the
    cost is over the runs both rows have."""
    kw = {
        "method": "vitvs",
        "backbone": "dense-sift",
        "rotation_fine": False,
        "rotation_score": "paper",
    }
    coarse, fine = ServoConfig(**kw, refine="none"), ServoConfig(**kw, refine="local")
    base = make_records(coarse)[2:]  # runs 2, 3 only: controller 7 and 8 ms
    make_run_dir(tmp_path / "coarse", coarse, base)
    recs = make_records(fine)
    for r in recs:
        r["time_per_iteration_ms"].update(refine=2.0)
        r["time_per_iteration_ms"]["control_total"] += 2.0  # 7, 8, 9, 10 ms
    make_run_dir(tmp_path / "fine", fine, recs)
    groups, _ = groups_of(tmp_path)
    rows = {r["label"]: r for r in csv_rows(precision_table(groups)["csv"])}
    f = rows["vitvs [dense-sift] refine local unperturbed [authors, bilinear]"]
    assert int(f["cost_runs"]) == 2
    assert float(f["cost"]) == pytest.approx(9.5 / 7.5, rel=1e-5)  # not 8.5 / 7.5


def test_outcomes_count_stops_and_convergence_by_wrapped_share(tmp_path):
    perturbed, clean = ServoConfig(method="orb", perturb="authors"), ServoConfig(method="orb")
    recs = make_records(perturbed)  # converged: runs 0, 1, 3 (settled); run 2 diverged
    for r, share in zip(recs, (0.01, 0.07, 0.25, 0.20), strict=True):
        r["perturb_wrapped_fraction"] = share
    recs[1]["stop_reason"] = "max_iterations"  # converged at the cap
    make_run_dir(tmp_path / "p", perturbed, recs, traj=False)
    make_run_dir(tmp_path / "c", clean, make_records(clean), traj=False)
    groups, _ = groups_of(tmp_path)
    t = outcomes_table(groups)
    rows = {r["label"]: r for r in csv_rows(t["csv"])}
    p, c = rows[perturbed.label], rows[clean.label]
    assert (p["settled_runs"], p["settled_converged"]) == ("2", "2")
    assert (p["max_iterations_runs"], p["diverged_runs"]) == ("1", "1")
    assert p["diverged_converged"] == "0"
    assert float(p["wrapped_mean"]) == pytest.approx(0.1325)
    # bins < 5%, 5-10%, 10-15%, 15-20%, >= 20%: 0.20 falls in the last (lower edges count)
    bins = [(p[f"wrapped_bin{i}_converged"], p[f"wrapped_bin{i}_runs"]) for i in range(5)]
    assert bins == [("1", "1"), ("1", "1"), ("0", "0"), ("0", "0"), ("1", "2")]
    line = next(ln for ln in t["md"].splitlines() if ln.startswith(f"| {perturbed.label}"))
    cells = "| 2 (2 conv.) | 1 (1 conv.) | 0 | 1 (0 conv.) | 13.2% | 1/1 | 1/1 | 0/0 | 0/0 | 1/2 |"
    assert cells in line
    assert c["wrapped_runs"] == "0" and c["wrapped_bin0_runs"] == ""  # unperturbed: no share


def test_paired_counts_runs_of_rows_with_the_same_starts(tmp_path):
    orb, akaze = ServoConfig(method="orb"), ServoConfig(method="akaze")
    other = ServoConfig(method="orb", pose_seed=7)  # other starts: paired with nothing
    strict = ServoConfig(method="akaze", protocol="strict")  # another ruler: nor this one
    conv = {"o": (1, 1, 0, 0, 1), "a": (1, 0, 1, 0, 1), "x": (1, 1, 1, 1, 1)}
    conv["s"] = (0, 1, 0, 1, 0)
    for name, cfg in (("o", orb), ("a", akaze), ("x", other), ("s", strict)):
        rows = [(bool(c), 1.0, 0.1, 2.0, 1.0, 1.2, 100) for c in conv[name]]
        make_run_dir(tmp_path / name, cfg, make_records(cfg, rows), traj=False)
    groups, _ = groups_of(tmp_path)
    t = paired_table(groups)
    (row,) = csv_rows(t["csv"])  # the pose-seed-7 row pairs with neither
    labels = {g.servo["method"] + str(g.servo["pose_seed"]) + g.servo["protocol"]: g.label
              for g in groups}  # fmt: skip
    assert {row["row_a"], row["row_b"]} == {labels["orb41authors"], labels["akaze41authors"]}
    a_only, b_only = (row["a_only"], row["b_only"])
    assert (row["paired"], row["both"], row["neither"]) == ("5", "2", "1")
    assert sorted((a_only, b_only)) == ["1", "1"] and float(row["p_mcnemar"]) == 1.0
    # runs that drew other textures are not paired; no common starts: no table
    make_run_dir(tmp_path / "x", other, make_records(other, [ROWS[0]]), traj=False)
    groups, _ = groups_of(tmp_path / "x")
    assert paired_table(groups) is None


def test_paired_p_is_mcnemars_exact_two_sided_value(tmp_path):
    """Known answer: 7 discordant runs all one way give p = 2 * 0.5**7 = 0.015625 (exact,
    two-sided); one the other way, 2 * (1 + 8) / 2**8 = 0.0703125."""
    orb, akaze = ServoConfig(method="orb"), ServoConfig(method="akaze")
    for flip, want in ((False, 0.015625), (True, 0.0703125)):
        conv = {"o": [1] * 8 + [0, 0], "a": [1] + [0] * 9}
        if flip:
            conv["a"][9] = 1  # one run only akaze converges
        for name, cfg in (("o", orb), ("a", akaze)):
            rows = [(bool(c), 1.0, 0.1, 2.0, 1.0, 1.2, 100) for c in conv[name]]
            make_run_dir(tmp_path / str(flip) / name, cfg, make_records(cfg, rows), traj=False)
        groups, _ = groups_of(tmp_path / str(flip))
        (row,) = csv_rows(paired_table(groups)["csv"])
        only = {row["row_a"]: row["a_only"], row["row_b"]: row["b_only"]}
        assert sorted(only.values()) == (["1", "7"] if flip else ["0", "7"])
        assert float(row["p_mcnemar"]) == pytest.approx(want, rel=1e-6)


def test_precision_cost_needs_the_same_configuration_without_refinement(tmp_path):
    fine = ServoConfig(method="vitvs", backbone="dense-sift", refine="local")
    other = ServoConfig(method="vitvs", backbone="dense-sift", refine="none", perturb="authors")
    make_run_dir(tmp_path / "fine", fine, make_records(fine))
    make_run_dir(tmp_path / "other", other, make_records(other))
    groups, _ = groups_of(tmp_path)
    assert all(r["cost"] == "" for r in csv_rows(precision_table(groups)["csv"]))


def test_table1_names_the_ruler_of_its_rows(tmp_path):
    authors = ServoConfig(method="orb")
    strict = ServoConfig(method="orb", protocol="strict")
    make_run_dir(tmp_path / "a", authors, make_records(authors))
    groups, _ = groups_of(tmp_path)
    assert "the authors' ruler" in table1(groups, False)["md"]
    assert "ideal PBVS" not in table1(groups, False)["md"]
    make_run_dir(tmp_path / "s", strict, make_records(strict))
    groups, _ = groups_of(tmp_path)
    md = table1(groups, False)["md"]
    assert "ape_reference authors: the authors' ruler" in md
    assert "ape_reference pbvs: against the ideal PBVS run" in md


def test_with_paper_appends_quoted_rows_only_with_known_cells(tmp_path):
    orb = ServoConfig(method="orb")
    make_run_dir(tmp_path / "a", orb, make_records(orb))
    groups, _ = groups_of(tmp_path)
    rows = csv_rows(table1(groups, with_paper=True)["csv"])
    quoted = {r["label"]: r for r in rows if r["source"] != "measured"}
    assert float(quoted["ORB, unperturbed (paper, quoted)"]["convergence_pct"]) == 98.6
    assert float(quoted["SIFT, perturbed (paper, quoted)"]["convergence_pct"]) == 24.0
    assert float(quoted["AKAZE, perturbed (paper, quoted)"]["convergence_pct"]) == 58.0
    assert quoted["AEVS (*?), unperturbed (paper, quoted)"]["convergence_pct"] == ""
    vit_p = quoted["ViT-VS, perturbed (paper, quoted)"]
    assert (vit_p["end_error_mm_mean"], vit_p["end_error_mm_std"]) == ("21.54", "12.11")
    # a cell not verified stays empty: no APE or length ratio is quoted, none is guessed
    assert all(r["ape_cm_mean"] == "" and "quoted" in r["source"] for r in quoted.values())
    assert len(rows) == 1 + len(quoted) == 1 + len(PAPER_TABLE1)


def test_configurations_are_never_averaged_but_seeds_and_copies_merge(tmp_path):
    a08 = ServoConfig(method="vitvs", backbone="dense-sift", alpha=0.8)
    a05 = ServoConfig(method="vitvs", backbone="dense-sift", alpha=0.5)
    s1 = ServoConfig(method="vitvs", backbone="dense-sift", alpha=0.8, seed=1)
    b2 = ServoConfig(method="vitvs", backbone="dense-sift", alpha=0.8, beta=2)
    make_run_dir(tmp_path / "a08", a08, make_records(a08))
    make_run_dir(tmp_path / "a05", a05, make_records(a05, ROWS[:2]))
    make_run_dir(tmp_path / "b2", b2, make_records(b2, ROWS[:1]))
    make_run_dir(tmp_path / "seed1", s1, make_records(s1, ROWS[:3]))  # pooled: seed is a repeat
    make_run_dir(tmp_path / "copy", a08, make_records(a08))  # same runs again: counted once
    groups, notes = groups_of(tmp_path)
    defaults = " rotation geometric fine roll refine local"
    by = {g.label.replace(defaults, ""): g for g in groups}
    assert all(defaults + " " in g.label for g in groups)
    assert sorted(by) == [
        "vitvs [dense-sift] unperturbed [authors, bilinear] (alpha=0.5, beta=1)",
        "vitvs [dense-sift] unperturbed [authors, bilinear] (alpha=0.8, beta=1)",
        "vitvs [dense-sift] unperturbed [authors, bilinear] (alpha=0.8, beta=2)",
    ]
    assert (
        len(by["vitvs [dense-sift] unperturbed [authors, bilinear] (alpha=0.8, beta=1)"].records)
        == 4 + 3
    )
    assert (
        len(by["vitvs [dense-sift] unperturbed [authors, bilinear] (alpha=0.5, beta=1)"].records)
        == 2
    )
    assert any("copy" in n and "counted once" in n for n in notes)


@pytest.mark.parametrize("sha", [None, "9" * 64], ids=["no hash (older records)", "hash"])
def test_rows_of_two_posters_say_which_poster_by_path(tmp_path, sha):
    # the poster's path tells the rows apart; its hash is not added to the label
    cfg = ServoConfig(method="orb")
    make_run_dir(tmp_path / "builtin", cfg, make_records(cfg))
    d = make_run_dir(tmp_path / "photo", cfg, make_records(cfg))
    config = json.loads((d / "config.json").read_text())
    scene = {**config["scene"], "poster_image": "/data/photo.png"}
    config["scene"] = scene if sha is None else {**scene, "poster_image_sha256": sha}
    (d / "config.json").write_text(json.dumps(config))
    groups, _ = groups_of(tmp_path)
    assert sorted(g.label for g in groups) == [
        "orb unperturbed [authors, bilinear] (poster built-in)",
        "orb unperturbed [authors, bilinear] (poster photo.png)",
    ]


def test_every_row_names_its_poster_where_the_rows_have_several(tmp_path):
    # rows whose labels differ anyway (another method) still say which poster they ran on
    orb, akaze = ServoConfig(method="orb"), ServoConfig(method="akaze")
    make_run_dir(tmp_path / "a", orb, make_records(orb))
    d = make_run_dir(tmp_path / "b", akaze, make_records(akaze))
    config = json.loads((d / "config.json").read_text())
    config["scene"] = {**config["scene"], "poster_image": "/data/photo.png"}
    (d / "config.json").write_text(json.dumps(config))
    groups, _ = groups_of(tmp_path)
    assert sorted(g.label for g in groups) == [
        "akaze unperturbed [authors, bilinear] (poster photo.png)",
        "orb unperturbed [authors, bilinear] (poster built-in)",
    ]
    # one poster: no poster in the labels
    (d / "config.json").write_text(
        json.dumps(
            {**config, "scene": json.loads(((tmp_path / "a") / "config.json").read_text())["scene"]}
        )
    )
    groups, _ = groups_of(tmp_path)
    assert all("poster" not in g.label for g in groups)


def test_one_poster_in_two_folders_is_one_row(tmp_path):
    # the row is the poster's content (its SHA-256), not the folder it lay in
    cfg = ServoConfig(method="orb")
    posters = {
        "a": ("/x/p.png", "1" * 64),
        "b": ("/y/p.png", "1" * 64),
        "c": ("/x/p.png", "2" * 64),
    }
    for name, (path, sha) in posters.items():
        d = make_run_dir(tmp_path / name, cfg, make_records(cfg))
        config = json.loads((d / "config.json").read_text())
        config["scene"] = {**config["scene"], "poster_image": path, "poster_image_sha256": sha}
        (d / "config.json").write_text(json.dumps(config))
    groups, _ = groups_of(tmp_path)
    assert sorted(len(g.dirs) for g in groups) == [1, 2]
    two = next(g for g in groups if len(g.dirs) == 2)
    assert sorted(p.name for p in two.dirs) == ["a", "b"]
    assert sorted(g.label for g in groups) == [
        f"orb unperturbed [authors, bilinear] (scene.poster_image_sha256={c * 12})" for c in "12"
    ]


def test_shards_merge_to_the_unsharded_table(tmp_path):
    cfg = ServoConfig(method="sift")
    rows = ROWS * 3  # 12 runs
    make_run_dir(tmp_path / "whole", cfg, make_records(cfg, rows))
    make_run_dir(tmp_path / "sharded", cfg, make_records(cfg, rows), shards=3)
    assert len(list((tmp_path / "sharded").glob("runs-shard*of3.jsonl"))) == 3
    whole, _ = groups_of(tmp_path / "whole")
    sharded, _ = groups_of(tmp_path / "sharded")
    tw, ts = table1(whole, False), table1(sharded, False)
    assert tw["md"] == ts["md"] and tw["tex"] == ts["tex"]
    strip = [{k: v for k, v in r.items() if k != "dirs"} for r in csv_rows(tw["csv"])]
    assert strip == [{k: v for k, v in r.items() if k != "dirs"} for r in csv_rows(ts["csv"])]
    assert [r["run"] for r in sharded[0].records] == list(range(12))


def test_truncated_last_line_is_skipped_with_a_warning_naming_the_file(tmp_path, capsys):
    cfg = ServoConfig(method="orb")
    d = make_run_dir(tmp_path / "killed", cfg, make_records(cfg), tail='{"run": 4, "label": "or')
    groups, notes = groups_of(d)
    assert len(groups[0].records) == 4
    assert notes == [
        f"{d / 'runs.jsonl'}: skipped a truncated last line (line 5; a job killed mid-write)"
    ]
    code, out, err = run_cli(
        ["report", str(d), "--out", str(tmp_path / "rep"), "--trajectories", "0"], capsys
    )
    assert code == 0, err
    assert f"vitvs: warning: {d / 'runs.jsonl'}: skipped a truncated last line" in err
    assert "skipped a truncated last line" in (tmp_path / "rep" / "index.md").read_text()


def test_a_bad_line_before_the_last_is_a_one_line_error(tmp_path, capsys):
    cfg = ServoConfig(method="orb")
    d = make_run_dir(tmp_path / "bad", cfg, make_records(cfg))
    lines = (d / "runs.jsonl").read_text().splitlines()
    lines[1] = lines[1][:20]
    (d / "runs.jsonl").write_text("\n".join(lines) + "\n")
    code, _, err = run_cli(["report", str(d), "--out", str(tmp_path / "rep")], capsys)
    assert_one_line_error(code, err, "runs.jsonl", "line 2 is not valid JSON")


# Table II and frame rate --------------------------------------------------------------------
def trial(i, cat, inst, backbone, ok, reason=None, **kw):
    return {
        "trial": i,
        "category": cat,
        "instance": inst,
        "backbone": backbone,
        "success": ok,
        "failure_reason": None if ok else reason,
        **kw,
    }


TRIALS = [
    trial(0, "mug", "mug_a", "dinov2_vits14", True),
    trial(1, "mug", "mug_a", "dinov2_vits14", False, "slipped"),
    trial(0, "mug", "mug_b", "dinov2_vits14", True),
    trial(0, "can", "can_a", "dinov2_vits14", False, "lost target"),
    trial(1, "can", "can_a", "dinov2_vits14", False, "slipped"),
    trial(0, "mug", "mug_a", "dense-sift", False, "slipped"),
    trial(0, "box", "box_1", "dinov2_vits14", True),
    trial(1, "box", "box_1", "dinov2_vits14", False, "dropped"),
]


def test_table2_counts_successes_per_instance_category_and_reasons(tmp_path):
    f = tmp_path / "g" / "trials.jsonl"
    f.parent.mkdir()
    f.write_text("".join(json.dumps(t) + "\n" for t in TRIALS + TRIALS[:1]))  # a duplicate
    notes = []
    t = table2(read_trials([f], notes))
    md = t["md"]
    assert "| mug | mug_a | 0/1 (0%) | 1/2 (50%) |" in md  # columns: dense-sift, dinov2_vits14
    assert "| **mug** | all | 0/1 (0%) | 2/3 (67%) |" in md
    assert "| **can** | all | - | 0/2 (0%) |" in md
    assert "| **all** | | 0/1 (0%) | 2/5 (40%) |" in md
    assert "| dinov2_vits14 | grasp | slipped | 2 |" in md
    assert "| dinov2_vits14 | grasp | lost target | 1 |" in md
    assert "| dinov2_vits14 | box_lifting | dropped | 1 |" in md
    assert "| dinov2_vits14 | 1/2 (50%) |" in md  # box lifting
    rows = {(r["task"], r["category"], r["instance"], r["backbone"]): r for r in csv_rows(t["csv"])}
    mug = rows[("grasp", "mug", "all", "dinov2_vits14")]
    assert (mug["trials"], mug["successes"], mug["failure_reasons"]) == ("3", "2", "slipped: 1")
    assert notes and "duplicate" in notes[0]


@pytest.mark.parametrize("missing", GraspTrialRecord.readable())
def test_a_trial_line_missing_a_readable_field_is_refused_naming_file_and_line(tmp_path, missing):
    f = tmp_path / "trials.jsonl"
    lines = [dict(t) for t in TRIALS[:3]]
    del lines[2][missing]
    f.write_text("".join(json.dumps(t) + "\n" for t in lines))
    with pytest.raises(InputFileError, match=rf"trials\.jsonl: line 3: not a grasp-sim trial "
                       rf"record \(missing {missing}\)$"):  # fmt: skip
        read_trials([f], [])


@pytest.mark.parametrize("task", ["box", "box_lifting", "box-lifting", None])
def test_box_lifting_reads_under_every_name_it_was_logged_with(tmp_path, task):
    """grasp-sim writes task "box"; older logs say "box_lifting" or give only the category."""
    trials = [t if t["category"] != "box" else {**t, "task": task} for t in TRIALS]
    f = tmp_path / "trials.jsonl"
    f.write_text("".join(json.dumps(t) + "\n" for t in trials))
    read = read_trials([f], [])
    assert [t["task"] for t in read] == ["grasp"] * 6 + ["box"] * 2
    ref = tmp_path / "ref.jsonl"
    ref.write_text("".join(json.dumps(t) + "\n" for t in TRIALS))  # no task at all
    assert table2(read) == table2(read_trials([ref], []))
    assert "| dinov2_vits14 | box_lifting | dropped | 1 |" in table2(read)["md"]
    assert "box_lifting,box,all,dinov2_vits14,2,1,50,dropped: 1" in table2(read)["csv"]


def grasp_sim_trials() -> list[dict]:
    """Whole grasp-sim trial lines: the golden ones (timings restored), other backbones, a box."""
    base = [json.loads(x) for x in GOLDEN_GRASP.read_text().splitlines()]
    out = []
    for i, r in enumerate(base):
        out.append({**r, "wall_time_s": 10.0 + i})
        out.append({**r, "backbone": "dinov2_vits14", "success": True, "failure_reason": None,
                    "wall_time_s": 30.0})  # fmt: skip
    box = {**base[0], "task": "box", "category": "box", "instance": "box", "reference": "box"}
    out.append({**box, "trial": 7, "success": True, "failure_reason": None, "wall_time_s": 20.0})
    out.append({**box, "trial": 8, "grasp": {"tcp_error_mm": None}, "wall_time_s": 0.5})
    return out


def test_grasp_sim_prints_the_table_ii_that_report_writes(tmp_path):
    from vitvs_cli.sim.grasp.run import format_table

    trials = grasp_sim_trials()
    f = tmp_path / "g" / "trials.jsonl"
    f.parent.mkdir()
    f.write_text("".join(json.dumps(t) + "\n" for t in trials))
    write_report([f.parent], tmp_path / "rep")
    written = (tmp_path / "rep" / "table2.md").read_text()
    head = "# Table II: grasp successes (successes/trials)\n\n"
    assert written.startswith(head)
    printed = format_table(trials)
    table, tail = printed.split("\n\ngrasps executed: ")
    assert table == written[len(head) :].rstrip("\n")
    assert "| mug | mug_black | 0/1 (0%) | 1/1 (100%) |" in table
    assert "| dense-sift | box_lifting | not_converged | 1 |" in table
    assert "| dense-sift | 1/2 (50%) |" in table  # box lifting
    # grasp-sim adds what its own records hold: the fingertip error and tilt of the 5 executed
    # grasps (golden trial 0 three times, trial 1 twice: the median is trial 0's; the golden
    # values move in their last digits between machines) and wall times 10 30 11 30 20 0.5
    g0 = json.loads(GOLDEN_GRASP.read_text().splitlines()[0])["grasp"]
    assert tail == (
        f"5/6; median at the fingertips {g0['tcp_error_mm']:.1f} mm, tilt {g0['tilt_deg']:.1f} "
        "deg; median wall time a trial 15.5 s"
    )


def timing(backbone, size, beta, ms, method="vitvs", machine="test machine"):
    return {
        "kind": "frame_rate",
        "method": method,
        "backbone": backbone,
        "input_size": size,
        "beta": beta,
        "weights": "random weights, timing only",
        "device": "cpu",
        "repeats": 3,
        "control_loop_ms": {"median": ms},
        "machine": {"description": machine},
    }


TIMINGS = [
    timing("dinov2_vits14", 224, 0, 100.0),
    timing("dinov2_vits14", 308, 0, 200.0),
    timing("dinov2_vits14", 224, 1, 125.0),
    timing("dense-sift", 224, 0, 20.0),
    timing("orb", None, None, 8.0, method="orb"),
]


def test_frame_rate_table_is_one_over_the_median(tmp_path):
    f = tmp_path / "frame_rate.jsonl"
    again = timing("dinov2_vits14", 224, 0, 50.0)  # timed again later: the last line counts
    f.write_text("".join(json.dumps(t) + "\n" for t in TIMINGS + [again]))
    t = frame_rate_tables(read_timings([f], []), [])
    rows = {(r["backbone"], r["input_size"], r["beta"]): r for r in csv_rows(t["csv"])}
    assert len(rows) == 5
    assert float(rows[("dinov2_vits14", "224", "0")]["fps"]) == pytest.approx(20.0)
    assert float(rows[("dinov2_vits14", "308", "0")]["fps"]) == pytest.approx(5.0)
    assert float(rows[("orb", "", "")]["fps"]) == pytest.approx(125.0)


def test_frame_rate_rows_with_a_refine_stage_are_their_own_rows(tmp_path):
    """commands/frame_rate.py --refine MODE times the step with that stage: a row of its own,
    named in the table, never the replacement of the paper's loop (absent refine = none)."""
    f = tmp_path / "frame_rate.jsonl"
    local = timing("dense-sift", 224, 0, 30.0) | {"refine": "local"}
    none = timing("dense-sift", 224, 0, 25.0) | {"refine": "none"}  # = the older line's key
    f.write_text("".join(json.dumps(t) + "\n" for t in TIMINGS + [local, none]))
    t = frame_rate_tables(read_timings([f], []), [])
    assert "| dense-sift, refine local | 224 | 0 |" in t["md"]
    fps = [float(r["fps"]) for r in csv_rows(t["csv"]) if r["backbone"] == "dense-sift"]
    assert sorted(fps) == pytest.approx([1000 / 30.0, 1000 / 25.0], rel=1e-4)  # 20 ms: replaced


# Every output --------------------------------------------------------------------------------
def test_every_table_and_plot_is_written_and_shown_in_index(tmp_path, capsys):
    logs = tmp_path / "logs"
    for alpha in (0.5, 0.8):
        cfg = ServoConfig(method="vitvs", backbone="dense-sift", alpha=alpha)
        make_run_dir(logs / f"a{alpha}", cfg, make_records(cfg, init_deg=[10, 50, 100, 170]))
    pbvs = ServoConfig(method="pbvs")
    make_run_dir(logs / "pbvs", pbvs, make_records(pbvs, ROWS[:2]))
    (logs / "grasp").mkdir()
    (logs / "grasp" / "trials.jsonl").write_text("".join(json.dumps(t) + "\n" for t in TRIALS))
    (logs / "frame_rate.jsonl").write_text("".join(json.dumps(t) + "\n" for t in TIMINGS))
    out = tmp_path / "report"
    code, stdout, err = run_cli(
        ["report", str(logs), "--out", str(out), "--with-paper", "--trajectories", "2"], capsys
    )
    assert code == 0, err
    expected = [
        "index.md",
        "table1.md",
        "table1.csv",
        "table1.tex",
        "precision.md",
        "precision.csv",
        "outcomes.md",
        "outcomes.csv",
        "paired.md",  # the alpha rows and pbvs share their starts
        "paired.csv",
        "table2.md",
        "table2.csv",
        "grasp_precision.md",
        "grasp_precision.csv",
        "frame_rate.md",
        "frame_rate.csv",
        "convergence.png",
        "end_errors.png",
        "errors_vs_iteration.png",
        "convergence_vs_rotation.png",
        "alpha_sweep.png",
        "frame_rate.png",
        "trajectories_01_pbvs-unperturbed-authors-bilinear.png",
        "table1_vs_paper.md",  # --with-paper
        "table1_vs_paper.csv",
        "convergence_vs_paper.png",
    ]
    written = [line.removeprefix("wrote ") for line in stdout.splitlines()]
    assert len(written) == len(expected) + 2  # + the two dense-sift trajectory plots
    index = (out / "index.md").read_text()
    for name in expected:
        assert (out / name).stat().st_size > 0, name
        assert str(out / name) in written
    for f in out.glob("*.png"):
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({f.name})" in index
    assert "(paper, quoted)" in index and "| **mug** | all |" in index
    assert "Skipped" not in index


def test_index_counts_a_repeated_run_line_once_as_the_tables_do(tmp_path):
    cfg = ServoConfig(method="orb")
    recs = make_records(cfg)
    d = make_run_dir(tmp_path / "orb", cfg, recs + [recs[1]], traj=False)
    write_report([d], tmp_path / "rep", sample=0)
    index = (tmp_path / "rep" / "index.md").read_text()
    assert f"| servo-sim | {d} | 4 runs (1 more line(s) of a run already read" in index
    assert "| 4 (3 conv.) |" in index  # Table I: the same 4


def test_a_report_from_one_kind_of_log_notes_the_missing_parts(tmp_path):
    cfg = ServoConfig(method="orb")
    d = make_run_dir(tmp_path / "orb", cfg, make_records(cfg), traj=False)
    res = write_report([d], tmp_path / "rep", sample=1)
    index = (tmp_path / "rep" / "index.md").read_text()
    assert "Skipped: no grasp-sim logs (trials.jsonl)" in index
    assert "No frame-rate logs" in index
    assert "α sweep (paper Fig. 5)\n\nSkipped" in index
    assert any("4 run(s) without a readable traj" in w for w in res.warnings)
    assert all(p.stat().st_size > 0 for p in res.written)
    # no trajectories at all: no empty plots, a line that says why
    assert "### Errors vs iteration\n\nSkipped, as the camera trajectories: no traj/" in index
    names = {p.name for p in res.written}
    assert "errors_vs_iteration.png" not in names
    assert not any(n.startswith("trajectories_") for n in names)


def test_records_without_trajectories_in_several_directories_are_one_warning(tmp_path):
    cfgs = {"a": ServoConfig(method="orb"), "b": ServoConfig(method="akaze")}
    dirs = [make_run_dir(tmp_path / n, c, make_records(c), traj=False) for n, c in cfgs.items()]
    res = write_report(dirs, tmp_path / "rep", sample=1)
    missing = [w for w in res.warnings if "without a readable traj" in w]
    assert len(missing) == 1 and "8 run(s) in 2 run directories" in missing[0], missing


# CLI errors ----------------------------------------------------------------------------------
def test_missing_directory_is_a_one_line_error(tmp_path, capsys):
    code, _, err = run_cli(["report", str(tmp_path / "nope"), "--out", str(tmp_path / "r")], capsys)
    assert_one_line_error(code, err, "nope", "not found")


def test_empty_directory_is_a_one_line_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    code, _, err = run_cli(["report", str(tmp_path / "empty"), "-o", str(tmp_path / "r")], capsys)
    assert_one_line_error(code, err, "empty", "no run logs")
    assert not (tmp_path / "r").exists()


def test_run_directory_without_runs_is_a_one_line_error(tmp_path, capsys):
    cfg = ServoConfig(method="orb")
    d = make_run_dir(tmp_path / "fresh", cfg, [])
    code, _, err = run_cli(["report", str(d), "-o", str(tmp_path / "r")], capsys)
    assert_one_line_error(code, err, "no finished runs")


def test_runs_without_config_is_a_one_line_error(tmp_path, capsys):
    cfg = ServoConfig(method="orb")
    d = make_run_dir(tmp_path / "x", cfg, make_records(cfg))
    (d / "config.json").unlink()
    code, _, err = run_cli(["report", str(tmp_path), "-o", str(tmp_path / "r")], capsys)
    assert_one_line_error(code, err, "config.json", "missing")


def test_no_run_directory_argument_is_a_one_line_error(capsys):
    code, _, err = run_cli(["report"], capsys)
    assert_one_line_error(code, err, "RUN_DIR")


def test_record_without_required_fields_names_file_and_line(tmp_path):
    cfg = ServoConfig(method="orb")
    d = make_run_dir(tmp_path / "x", cfg, [{"run": 0}])
    with pytest.raises(InputFileError, match=r"runs\.jsonl: line 1: not a servo-sim run record"):
        read_run_dir(d, [])


def test_report_reads_files_only_and_never_imports_the_simulators():
    import subprocess
    import sys

    code = (
        "import sys, vitvs_cli.report, vitvs_cli.summary; "
        "print(sorted(m for m in sys.modules if m.startswith('vitvs_cli.sim')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    from vitvs_cli.report import inputs

    # the record keys a reader needs are listed in vitvs_cli.records only (Record.READABLE)
    src = "".join(p.read_text() for p in Path(inputs.__file__).parent.glob("*.py"))
    for name in ("RUN_FIELDS", "TRIAL_FIELDS", "READABLE =", '"initial_error_m",', '"instance",'):
        assert name not in src, name


@pytest.mark.parametrize("missing", ServoRunRecord.readable())
def test_a_run_line_missing_a_readable_field_is_refused_naming_file_and_line(tmp_path, missing):
    cfg = ServoConfig(method="orb")
    recs = make_records(cfg)
    del recs[1][missing]
    d = make_run_dir(tmp_path / "x", cfg, recs, traj=False)
    with pytest.raises(InputFileError, match=rf"runs\.jsonl: line 2: not a servo-sim run record "
                       rf"\(missing {missing}\)$"):  # fmt: skip
        read_run_dir(d, [])


def test_a_run_line_with_only_the_readable_fields_reads(tmp_path):
    """Older or hand-made records: the fields outside ServoRunRecord.readable() may be absent."""
    cfg = ServoConfig(method="orb")
    recs = [{k: r[k] for k in ServoRunRecord.readable()} for r in make_records(cfg)]
    assert set(ServoRunRecord.required()) - set(recs[0])  # some required fields are absent
    d = make_run_dir(tmp_path / "x", cfg, recs)
    (g,) = group_runs([read_run_dir(d, [])], [])
    assert len(g.records) == len(ROWS)
    t = table1([g], with_paper=False)
    assert "| 4 (3 conv.) | 75.0% | 2.00 ± 0.82 |" in t["md"]


def test_table2_splits_reference_and_unseen_instances_where_the_lines_say_so():
    """grasp-sim marks the reference instance (same_instance); the paper's Table II is unseen."""

    def g(i, inst, same, ok):
        return {**trial(i, "mug", inst, "dense-sift", ok, None if ok else "missed"),
                "same_instance": same}  # fmt: skip

    ts = [g(0, "mug", True, True), g(1, "mug", True, True), g(2, "mug_b", False, False),
          g(3, "mug_c", False, True)]  # fmt: skip
    t = table2(ts)
    md = t["md"]
    assert "| mug | mug (reference) | 2/2 (100%) |" in md
    assert "| mug | unseen | 1/2 (50%) |" in md
    assert "| **all** | same instance | 2/2 (100%) |" in md
    assert "| **all** | unseen | 1/2 (50%) |" in md
    assert "| **all** | | 3/4 (75%) |" in md
    rows = {(r["category"], r["instance"]): r for r in csv_rows(t["csv"])}
    assert (rows[("mug", "unseen")]["trials"], rows[("mug", "unseen")]["successes"]) == ("2", "1")
    assert "unseen" not in table2(TRIALS)["md"]  # lines without the flag: no split rows


def grasp_dir(
    path: Path, trials: list[dict], seed=0, max_iterations=400, kind="grasp", **grasp_sim
) -> Path:
    """A grasp-sim run directory: config.json (its compared sections) + trials.jsonl."""
    path.mkdir(parents=True)
    cfg = {
        "scene": {"kind": kind, "control": {"max_iterations": max_iterations, "gain": 0.6}},
        "grasp_sim": {"backbone": "dense-sift", "mask": "depth", "refine": "none",
                      "refine_options": {}, "seed": seed, **grasp_sim},
        "objects": {"generator_version": 1},
    }  # fmt: skip
    (path / "config.json").write_text(json.dumps(cfg))
    (path / "trials.jsonl").write_text("".join(json.dumps(t) + "\n" for t in trials))
    return path


def test_table2_keeps_grasp_configurations_apart_whatever_the_trial_ids(tmp_path):
    """The same trials under --refine none and local, or another step cap, are three columns
    (before, the second directory's trials were dropped as duplicates of the first's)."""
    ok = [trial(0, "mug", "mug", "dense-sift", True), trial(1, "mug", "mug", "dense-sift", True)]
    bad = [{**t, "success": False, "failure_reason": "missed"} for t in ok]
    a = grasp_dir(tmp_path / "none", bad)
    b = grasp_dir(tmp_path / "local", ok, refine="local", refine_options={"local_method": "lk"})
    c = grasp_dir(tmp_path / "local800", ok[:1], max_iterations=800, refine="local",
                  refine_options={"local_method": "lk"})  # fmt: skip
    # box lifting with the same method: another task, the same column (as the paper's table)
    box = [{**trial(0, "box", "box", "dense-sift", True), "task": "box"}]
    d = grasp_dir(tmp_path / "box", box, max_iterations=300, kind="box")
    notes: list[str] = []
    files = [a / "trials.jsonl", b / "trials.jsonl", c / "trials.jsonl", d / "trials.jsonl"]
    trials = read_trials(files, notes)
    assert notes == [] and len(trials) == 6
    md = table2(trials)["md"]
    assert "| dense-sift | 1/1 (100%) |" in md  # box lifting, in the refine-none column
    head = (
        "| category | instance | dense-sift | dense-sift, refine local (max_iterations=400) "
        "| dense-sift, refine local (max_iterations=800) |"
    )
    assert head in md
    assert "| mug | mug | 0/2 (0%) | 2/2 (100%) | 1/1 (100%) |" in md
    assert "| dense-sift | grasp | missed | 2 |" in md
    assert md.count("| configuration | task | failure reason | count |") == 1
    rows = csv_rows(table2(trials)["csv"])
    assert {r["configuration"] for r in rows} == {
        "dense-sift",
        "dense-sift, refine local (max_iterations=400)",
        "dense-sift, refine local (max_iterations=800)",
    }
    assert {r["backbone"] for r in rows} == {"dense-sift"}


def test_table2_pools_copies_and_seeds_of_one_grasp_configuration(tmp_path):
    ts = [trial(0, "mug", "mug", "dense-sift", True), trial(1, "mug", "mug", "dense-sift", False,
                                                            "missed")]  # fmt: skip
    a = grasp_dir(tmp_path / "a", ts)
    b = grasp_dir(tmp_path / "copy", ts)  # the same trials again: counted once
    c = grasp_dir(tmp_path / "seed1", ts[:1], seed=1)  # another seed: other trials, pooled
    notes: list[str] = []
    trials = read_trials([a / "trials.jsonl", b / "trials.jsonl", c / "trials.jsonl"], notes)
    assert len(trials) == 3 and len(notes) == 1 and "2 duplicate" in notes[0]
    md = table2(trials)["md"]
    assert "| category | instance | dense-sift |" in md and "| mug | mug | 2/3 (67%) |" in md
    # a trials file without its config.json beside a configured one of the same backbone
    loose = tmp_path / "loose" / "trials.jsonl"
    loose.parent.mkdir()
    loose.write_text(json.dumps(ts[0]) + "\n")
    md = table2(read_trials([a / "trials.jsonl", loose], []))["md"]
    assert "| category | instance | dense-sift | dense-sift (no config.json) |" in md


def test_grasp_precision_per_column_with_the_cost_of_refinement(tmp_path):
    def t(i, ok, tcp, cam, stop, ms):
        return {**trial(i, "mug", "mug", "dense-sift", ok, None if ok else "missed"),
                "grasp": {"tcp_error_mm": tcp, "tilt_deg": 1.0}, "end_error_mm": cam,
                "servo_stop_reason": stop, "iterations": 100 + i,
                "time_per_iteration_ms": ms}  # fmt: skip

    coarse = {"features": 20.0, "matching": 10.0, "control": 0.0, "render": 50.0}
    fine = {**coarse, "refine": 10.0}
    a = grasp_dir(tmp_path / "none", [t(0, False, 20.0, 30.0, "settled", coarse),
                                      t(1, True, 10.0, 10.0, "settled", coarse)])  # fmt: skip
    b = grasp_dir(tmp_path / "local", [t(0, True, 2.0, 1.0, "settled", fine),
                                       t(1, True, 4.0, 3.0, "max_iterations", fine),
                                       t(2, False, None, 50.0, "lost", fine)],
                  refine="local", refine_options={"local_method": "lk"})  # fmt: skip
    p = grasp_precision_table(read_trials([a / "trials.jsonl", b / "trials.jsonl"], []))
    rows = {r["column"]: r for r in csv_rows(p["csv"])}
    none, local = rows["dense-sift"], rows["dense-sift, refine local"]
    assert (none["trials"], none["successes"], none["settled"], none["at_cap"]) == (
        "2",
        "1",
        "2",
        "0",
    )
    assert (local["successes"], local["settled"], local["at_cap"], local["grasps"]) == (
        "2", "1", "1", "2")  # fmt: skip
    assert float(local["tcp_error_mm_median"]) == 3.0  # the executed grasps only
    assert float(local["end_error_mm_median"]) == 3.0  # the camera: every trial
    assert float(none["controller_ms"]) == 30.0 and float(local["controller_ms"]) == 40.0
    assert float(local["cost"]) == pytest.approx(40 / 30, rel=1e-4) and none["cost"] == ""
    assert (
        float(local["own_cost"]) == pytest.approx(40 / 30, rel=1e-4)
        and float(none["own_cost"]) == 1
    )
    assert "| dense-sift, refine local | 2/3 | 1 | 1 | 3.0 / 3.0 ± 1.0 |" in p["md"]
    # hand-made lines without the optional fields: dashes, not numbers
    bare = grasp_precision_table([trial(0, "mug", "mug", "orb", True)])
    assert "| orb | 1/1 | 0 | 0 | - | - | - | - | - |" in bare["md"]


def test_grasp_cost_compares_the_trials_both_columns_have(tmp_path):
    """A refined column with more trials than its --refine none column (a longer sitting):
    the cost is over the trials both have, as servo-sim's rows are paired by run."""

    def t(i, ms, refine=10.0):
        return {**trial(i, "mug", "mug", "dense-sift", True),
                "time_per_iteration_ms": {"features": ms, "refine": refine}}  # fmt: skip

    a = grasp_dir(tmp_path / "none", [t(0, 30.0, 0.0), t(1, 30.0, 0.0)])
    b = grasp_dir(tmp_path / "local", [t(0, 30.0), t(1, 30.0), t(2, 300.0), t(3, 300.0)],
                  refine="local")  # fmt: skip
    p = grasp_precision_table(read_trials([a / "trials.jsonl", b / "trials.jsonl"], []))
    rows = {r["column"]: r for r in csv_rows(p["csv"])}
    # trials 0 and 1: 40 ms refined against 30 (the medians over all trials: 175 / 30)
    assert float(rows["dense-sift, refine local"]["cost"]) == pytest.approx(40 / 30, rel=1e-4)
    c = grasp_dir(tmp_path / "seed1", [t(0, 300.0), t(1, 300.0)], seed=1, refine="local")
    p = grasp_precision_table(read_trials([a / "trials.jsonl", c / "trials.jsonl"], []))
    (row,) = [r for r in csv_rows(p["csv"]) if r["column"] != "dense-sift"]
    assert row["cost"] == ""  # another seed: other trials, nothing to compare with


# Records and config.json that would break a table later: refused when read -----------------
@pytest.mark.parametrize(
    "field, value, message",
    [
        ("initial_error_deg", None, "initial_error_deg is null"),
        ("iterations", None, "iterations is null"),
        ("stop_reason", ["diverged"], "stop_reason must be a string"),
        ("method", 3, "method must be a string"),
        ("time_per_iteration_ms", [1, 2], "time_per_iteration_ms must be an object"),
        ("time_per_iteration_ms", {"control_total": "fast"}, "control_total must be a finite"),
        ("time_per_iteration_ms", {"render": -1.0}, "render must be a finite number >= 0"),
    ],
)
def test_a_run_line_of_the_wrong_type_is_a_one_line_error(tmp_path, capsys, field, value, message):
    cfg = ServoConfig(method="orb")
    recs = make_records(cfg)
    recs[1][field] = value
    d = make_run_dir(tmp_path / "x", cfg, recs, traj=False)
    code, _, err = run_cli(["report", str(d), "--out", str(tmp_path / "rep")], capsys)
    assert_one_line_error(code, err, "runs.jsonl", "line 2", message)
    assert not (tmp_path / "rep").exists()
    assert list(tmp_path.iterdir()) == [d]  # nothing half-written beside it either


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda c: c.update(scene="builtin"), '"scene" must be an object'),
        (lambda c: c["servo"].update(alpha=[0.8]), "servo.alpha has the wrong type"),
        (lambda c: c["servo"].update(method=None), "servo.method has the wrong type"),
        (lambda c: c["servo"].update(rotation_compensation=1), "servo.rotation_compensation"),
    ],
)
def test_a_config_of_the_wrong_type_is_a_one_line_error(tmp_path, capsys, edit, message):
    cfg = ServoConfig(method="orb")
    d = make_run_dir(tmp_path / "x", cfg, make_records(cfg), traj=False)
    config = json.loads((d / "config.json").read_text())
    edit(config)
    (d / "config.json").write_text(json.dumps(config))
    code, _, err = run_cli(["report", str(d), "--out", str(tmp_path / "rep")], capsys)
    assert_one_line_error(code, err, "config.json", message)
    assert not (tmp_path / "rep").exists()


def test_runs_of_another_method_in_a_directory_are_refused(tmp_path):
    orb, akaze = ServoConfig(method="orb"), ServoConfig(method="akaze")
    recs = make_records(orb) + [{**r, "run": r["run"] + 10} for r in make_records(akaze)]
    d = make_run_dir(tmp_path / "x", orb, recs, traj=False)
    with pytest.raises(InputFileError, match=r"line 5: a 'akaze' run in a directory of 'orb'"):
        read_run_dir(d, [])


def test_a_partial_row_and_a_column_with_fewer_values_are_noted(tmp_path):
    cfg = ServoConfig(method="orb")
    recs = make_records(cfg)
    recs[0]["ape_cm"] = None  # a converged run without its APE
    d = make_run_dir(tmp_path / "x", cfg, recs, traj=False)
    config = json.loads((d / "config.json").read_text())
    config["poses"] = {"n": 10}
    (d / "config.json").write_text(json.dumps(config))
    (g,), notes = groups_of(d)
    assert f"{d}: 1 of 3 converged runs have no ape_cm; its figures are over the other 2" in notes
    assert f"{d}: 4 of the 10 poses finished (a partial row: its figures are over these " \
        "runs only)" in notes  # fmt: skip
    assert table1([g], with_paper=False)["summaries"][g.label]["ape_cm"][0] == pytest.approx(3.5)
    # each table file opened on its own says so too, not only index.md
    out = tmp_path / "rep"
    write_report([d], out, sample=0)
    for name in ("table1.md", "precision.md", "outcomes.md"):
        assert "a partial row" in (out / name).read_text(), name


def test_a_report_that_fails_half_way_leaves_out_as_it_was(tmp_path, monkeypatch):
    from vitvs_cli.report import index

    cfg = ServoConfig(method="orb")
    d = make_run_dir(tmp_path / "runs", cfg, make_records(cfg), traj=False)
    out = tmp_path / "rep"
    write_report([d], out)
    before = {f.name: f.read_bytes() for f in out.iterdir()}
    assert "index.md" in before and "end_errors.png" in before
    make_records_2 = make_records(cfg, rows=ROWS[:2])
    make_run_dir(tmp_path / "runs", cfg, make_records_2, traj=False)  # other content

    def broken(*args):
        raise RuntimeError("plot failed")

    monkeypatch.setattr(index, "plot_end_errors", broken)
    with pytest.raises(RuntimeError, match="plot failed"):
        write_report([d], out)
    assert {f.name: f.read_bytes() for f in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep", "runs"]  # no staging left
    monkeypatch.undo()
    res = write_report([d], out)
    assert "| 2 (2 conv.) |" in (out / "table1.md").read_text()
    assert res.written[0] == out / "index.md" and all(p.parent == out for p in res.written)


def test_a_folder_in_the_way_of_a_report_file_is_named_and_nothing_moves(tmp_path):
    from vitvs_cli.errors import OutputFileError

    cfg = ServoConfig(method="orb")
    d = make_run_dir(tmp_path / "runs", cfg, make_records(cfg), traj=False)
    out = tmp_path / "rep"
    write_report([d], out)
    (out / "table1.md").unlink()
    (out / "table1.md").mkdir()
    before = {f.name: f.read_bytes() for f in out.iterdir() if f.is_file()}
    with pytest.raises(OutputFileError, match=r"rep/table1.md: cannot write \(a folder is in"):
        write_report([d], out)
    assert {f.name: f.read_bytes() for f in out.iterdir() if f.is_file()} == before


def test_a_new_report_into_the_same_out_leaves_none_of_the_old_ones_files(tmp_path):
    """Two rows with the same starts give paired.md; a report of one row into the same
    folder must not leave it there (index.md would not say where it came from). A file that
    is not the report's own stays."""
    orb, akaze = ServoConfig(method="orb"), ServoConfig(method="akaze")
    a = make_run_dir(tmp_path / "a", orb, make_records(orb), traj=False)
    b = make_run_dir(tmp_path / "b", akaze, make_records(akaze), traj=False)
    out = tmp_path / "rep"
    write_report([a, b], out, sample=0)
    assert (out / "paired.md").is_file() and (out / "paired.csv").is_file()
    (out / "notes.txt").write_text("mine")
    with open(out / "index.md", "a") as f:  # linked from a hand-edited index: still not ours
        f.write("\nSee [my notes](notes.txt).\n")
    res = write_report([a], out, sample=0)
    assert not (out / "paired.md").exists() and not (out / "paired.csv").exists()
    assert (out / "notes.txt").read_text() == "mine"
    left = {f.name for f in out.iterdir()} - {"notes.txt"}
    assert left == {f.name for f in res.written}


def test_wilson_interval_known_values():
    from vitvs_cli.summary import wilson_interval

    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)  # not empty at 0/n
    assert wilson_interval(500, 500) == pytest.approx((0.9924, 1.0), abs=1e-4)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    # exactly 1 (and 0) at the ends: a bar at 100% must not get a negative whisker
    assert all(wilson_interval(n, n)[1] == 1.0 and wilson_interval(0, n)[0] == 0.0
               for n in range(1, 1001))  # fmt: skip


def test_a_row_where_every_run_converged_is_plotted(tmp_path):
    """100/100 (a Wilson bound a hair below 1 in floating point made matplotlib refuse the
    whisker: the report of the stored records failed)."""
    cfg = ServoConfig(method="orb")
    rows = [(True, 1.0, 0.1, 2.0, 1.0, 1.2, 100)] * 100
    d = make_run_dir(tmp_path / "x", cfg, make_records(cfg, rows), traj=False)
    res = write_report([d], tmp_path / "rep", sample=0)
    assert (tmp_path / "rep" / "convergence.png") in res.written


def test_rows_whose_configs_differ_only_in_a_null_setting_share_their_starts(tmp_path):
    """Older records lack scene.poster_image_sha256 where newer ones write null (the built-in
    poster): the same starts, so their runs pair (and share a convergence panel)."""
    orb, akaze = ServoConfig(method="orb"), ServoConfig(method="akaze")
    rows = [(bool(c), 1.0, 0.1, 2.0, 1.0, 1.2, 100) for c in (1, 0, 1)]
    make_run_dir(tmp_path / "o", orb, make_records(orb, rows), traj=False)
    old = make_run_dir(tmp_path / "a", akaze, make_records(akaze, rows), traj=False)
    cfg = json.loads((old / "config.json").read_text())
    assert cfg["scene"].pop("poster_image_sha256", "absent") is None
    (old / "config.json").write_text(json.dumps(cfg))
    groups, _ = groups_of(tmp_path)
    (row,) = csv_rows(paired_table(groups)["csv"])
    assert (row["paired"], row["both"], row["neither"]) == ("3", "2", "1")
    # an old record of an image poster (a path, no hash) is not the built-in poster's starts
    cfg["scene"]["poster_image"] = "/somewhere/photo.png"
    (old / "config.json").write_text(json.dumps(cfg))
    groups, _ = groups_of(tmp_path)
    assert paired_table(groups) is None


def test_split_label_keeps_each_rows_options_and_shares_the_condition():
    from vitvs_cli.report.plots import _split_label

    labels = [
        "vitvs [sift] refine local perturbed (authors) [authors, bilinear]",
        "vitvs [sift] fine roll refine local perturbed (authors) [authors, bilinear]",
        "vitvs [sift] perturbed (authors) [authors, bilinear]",
    ]
    prefix, middles, suffix = _split_label(labels)
    assert prefix == "vitvs [sift]" and suffix == "perturbed (authors) [authors, bilinear]"
    # "refine local" is shared by two rows only; the third row (no option) keeps the method
    assert middles == ["refine local", "fine roll refine local", "vitvs [sift]"]
    # rows that differ in a condition only (the filter) keep the words around it
    prefix, middles, suffix = _split_label(
        ["orb perturbed (authors) [authors, bilinear] (poster a.png)",
         "orb perturbed (authors) [authors, mipmap] (poster a.png)"]
    )  # fmt: skip
    assert (prefix, suffix) == ("orb", "(poster a.png)")
    assert middles == [
        "perturbed (authors) [authors, bilinear]",
        "perturbed (authors) [authors, mipmap]",
    ]
    assert _split_label(["orb unperturbed [authors, bilinear]"]) == (
        "orb unperturbed [authors, bilinear]",
        ["orb unperturbed [authors, bilinear]"],
        "",
    )


def test_many_rows_are_drawn_one_panel_per_set_of_starts(tmp_path, monkeypatch):
    from vitvs_cli.report import plots

    figs = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figs.append(fig) or path)
    groups = []
    for seed in (41, 7):  # two sets of starts, four rows each: over _ONE_AXES_ROWS
        for m in ("sift", "orb", "akaze", "pbvs"):
            cfg = ServoConfig(method=m, pose_seed=seed)
            d = make_run_dir(tmp_path / f"{m}{seed}", cfg, make_records(cfg), traj=False)
            groups += groups_of(d)[0]
    assert len(groups) == 8 > plots._ONE_AXES_ROWS
    plots.plot_convergence_vs_rotation(groups, tmp_path / "c.png")
    (fig,) = figs
    shown = [s for s in fig.subfigs if s.get_visible()]
    assert len(shown) == 2
    colours = []
    for sub in shown:  # four lines each, named by method only; the condition is the title
        rate_ax = sub.axes[0]
        names = [t.get_text() for t in sub.legends[0].get_texts()]
        assert sorted(names) == ["akaze", "orb", "pbvs", "sift"]
        assert rate_ax.get_title().startswith("unperturbed")
        lines = {ln.get_label(): ln.get_color() for ln in rate_ax.get_lines()}
        assert len({k: v for k, v in lines.items() if k in names}) == 4
        colours.append({k: lines[k] for k in names})
    assert colours[0] == colours[1]  # a method has one colour in every panel


# Odd inputs (a review's probes, each one a defect once) -----------------------------------------
def test_a_key_one_directory_lacks_and_another_holds_as_null_gives_two_labels(tmp_path):
    """Grouped apart (the keys differ), so named apart: no row's figures replace another's."""
    cfg = ServoConfig(method="orb")
    make_run_dir(tmp_path / "new", cfg, make_records(cfg), traj=False)
    old = make_run_dir(tmp_path / "old", cfg, make_records(cfg, [ROWS[2]] * 4), traj=False)
    c = json.loads((old / "config.json").read_text())
    c["scene"] = {**c["scene"], "poster_image_sha256": None}
    del c["scene"]["poster_image_sha256"]  # written before the key existed
    (old / "config.json").write_text(json.dumps(c))
    c["scene"]["poster_image_sha256"] = None
    (tmp_path / "new" / "config.json").write_text(json.dumps(c))
    groups, _ = groups_of(tmp_path)
    assert len(groups) == 2 and len({g.label for g in groups}) == 2, [g.label for g in groups]
    rows = csv_rows(table1(groups, with_paper=False)["csv"])
    assert sorted(r["converged"] for r in rows) == ["0", "3"]


def test_paired_runs_of_a_row_pooling_two_seeds_pair_by_seed(tmp_path):
    """Row A pools seeds 0 and 1 (run i twice); row B has seed 0: run i of seed 0 pairs with
    run i of seed 0, and seed 1's runs pair with nothing (the last seed read used to win)."""
    g0 = ServoConfig(method="orb")
    g1 = ServoConfig(method="orb", seed=1)
    b = ServoConfig(method="akaze")
    conv = lambda c: [(bool(x), 1.0, 0.1, 2.0, 1.0, 1.2, 100) for x in c]  # noqa: E731
    make_run_dir(tmp_path / "g0", g0, make_records(g0, conv([1, 1, 1, 0])), traj=False)
    make_run_dir(tmp_path / "g1", g1, make_records(g1, conv([0, 0, 0, 0])), traj=False)
    make_run_dir(tmp_path / "b", b, make_records(b, conv([1, 0, 0, 0])), traj=False)
    groups, _ = groups_of(tmp_path)
    (row,) = csv_rows(paired_table(groups)["csv"])
    only = {row["row_a"]: row["a_only"], row["row_b"]: row["b_only"]}
    orb = next(g.label for g in groups if g.servo["method"] == "orb")
    assert (row["paired"], row["both"], row["neither"]) == ("4", "1", "1")
    assert only[orb] == "2"


def test_a_run_directory_inside_another_is_read_too(tmp_path):
    orb, akaze = ServoConfig(method="orb"), ServoConfig(method="akaze")
    outer = make_run_dir(tmp_path / "a", orb, make_records(orb), traj=False)
    make_run_dir(outer / "sub", akaze, make_records(akaze), traj=False)
    groups, _ = groups_of(tmp_path)
    assert sorted(g.servo["method"] for g in groups) == ["akaze", "orb"]


def test_a_report_into_a_run_directory_is_refused(tmp_path, capsys):
    orb = ServoConfig(method="orb")
    a = make_run_dir(tmp_path / "a", orb, make_records(orb), traj=False)
    before = sorted(p.name for p in a.iterdir())
    code, _, err = run_cli(["report", str(tmp_path), "-o", str(a), "--trajectories", "0"], capsys)
    assert_one_line_error(code, err, str(a), "run directory")
    assert sorted(p.name for p in a.iterdir()) == before


@pytest.mark.parametrize("share", [True, -0.5, 7.0, "0.2"])
def test_a_wrapped_share_outside_zero_to_one_is_refused_naming_the_line(tmp_path, share):
    cfg = ServoConfig(method="orb", perturb="authors")
    recs = make_records(cfg)
    recs[2]["perturb_wrapped_fraction"] = share
    make_run_dir(tmp_path / "p", cfg, recs, traj=False)
    with pytest.raises(InputFileError, match="line 3: perturb_wrapped_fraction"):
        groups_of(tmp_path)


def test_a_row_pooling_seeds_counts_the_poses_of_every_seed_as_planned(tmp_path):
    s0, s1 = ServoConfig(method="orb"), ServoConfig(method="orb", seed=1)
    for name, cfg, n in (("s0", s0, 4), ("s1", s1, 2)):
        d = make_run_dir(tmp_path / name, cfg, make_records(cfg, ROWS[:n]), traj=False)
        c = json.loads((d / "config.json").read_text())
        c["poses"] = {"n": 4}
        (d / "config.json").write_text(json.dumps(c))
    groups, notes = groups_of(tmp_path)
    assert len(groups[0].records) == 6
    assert any("6 of the 8 poses finished" in n for n in notes), notes


@pytest.mark.parametrize(
    "poses, needle",
    [({"n": 3}, "line 4: run 3 of a directory started for 3 poses"), ({"n": "10"}, "poses.n")],
    ids=["run-beyond-n", "n-a-string"],
)
def test_a_run_beyond_the_planned_poses_or_a_bad_count_is_refused(tmp_path, poses, needle):
    cfg = ServoConfig(method="orb")
    d = make_run_dir(tmp_path / "a", cfg, make_records(cfg), traj=False)  # runs 0..3
    c = json.loads((d / "config.json").read_text())
    c["poses"] = poses
    (d / "config.json").write_text(json.dumps(c))
    with pytest.raises(InputFileError, match=needle):
        groups_of(tmp_path)


def test_rows_without_a_seed_in_common_pair_runs_each_holds_once(tmp_path):
    """Row A pools seeds 0 and 1 (seed 1 only runs 0-1), row B has seed 2: runs 2-3, which A
    holds once, pair; runs 0-1, held twice, do not (which of A's to pair is not known)."""
    conv = lambda c: [(bool(x), 1.0, 0.1, 2.0, 1.0, 1.2, 100) for x in c]  # noqa: E731
    a0, a1 = ServoConfig(method="orb"), ServoConfig(method="orb", seed=1)
    b = ServoConfig(method="akaze", seed=2)
    make_run_dir(tmp_path / "a0", a0, make_records(a0, conv([1, 1, 1, 0])), traj=False)
    make_run_dir(tmp_path / "a1", a1, make_records(a1, conv([0, 0])), traj=False)
    make_run_dir(tmp_path / "b", b, make_records(b, conv([1, 1, 0, 0])), traj=False)
    groups, _ = groups_of(tmp_path)
    (row,) = csv_rows(paired_table(groups)["csv"])
    assert (row["paired"], row["neither"]) == ("2", "1")

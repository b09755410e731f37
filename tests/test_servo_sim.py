"""servo-sim: PBVS reference, classical IBVS, the vitvs loop, logs, resume, shards, errors."""

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vitvs_cli.cli import main
from vitvs_cli.errors import ConfigError
from vitvs_cli.record import read_entities
from vitvs_cli.runs import read_records as read_runs
from vitvs_cli.sim.metrics import (
    ape_line,
    ape_pbvs,
    authors_ruler,
    path_length,
    run_metrics,
    summarize,
)
from vitvs_cli.sim.scene import load_scene
from vitvs_cli.sim.servo_run import ServoConfig, World, roll, run_one, start_poses


def run(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    o = capsys.readouterr()
    return e.value.code, o.out, o.err


def test_pbvs_converges_from_20_poses():
    cfg = ServoConfig(method="pbvs", protocol="strict")
    world = World(load_scene(), cfg)
    poses = start_poses(cfg, 20)
    for i in range(20):
        r = run_one(world, i, poses[i]).record
        assert r["converged"] and r["stop_reason"] == "settled", r
        assert r["ape_cm"] == pytest.approx(0.0, abs=1e-9)  # PBVS is its own reference
        assert r["length_ratio"] == pytest.approx(1.0)


@pytest.mark.parametrize("run_id", [0, 1])
def test_orb_ibvs_converges(run_id):
    cfg = ServoConfig(method="orb", protocol="strict")
    world = World(load_scene(), cfg)
    res = run_one(world, run_id, start_poses(cfg, 2)[run_id])
    r = res.record
    assert r["converged"], r
    assert r["end_error_mm"] < 10 and r["end_error_deg"] < 1
    assert res.arrays["poses"].shape == (r["iterations"] + 1, 4, 4)
    assert np.all(res.arrays["pairs"] == 24)


def test_orb_recording_shows_colour_and_replays_the_same_run():
    # ORB runs on grey renders; a recorder gets colour frames of the same poses, and recording
    # does not change the run (what --record failed relies on when it replays).
    cfg = ServoConfig(method="orb", max_iterations=15, protocol="strict")
    world = World(load_scene(), cfg)
    T_start = start_poses(cfg, 1)[0]

    class Recorder:
        def __init__(self):
            self.frames = []

        def step(self, it, T, frame, step):
            self.frames.append((T, frame.rgb))

    rec = Recorder()
    a = run_one(world, 0, T_start)
    b = run_one(world, 0, T_start, rec)
    np.testing.assert_array_equal(a.arrays["poses"], b.arrays["poses"])
    assert len(rec.frames) == 15
    T, rgb = rec.frames[3]
    np.testing.assert_array_equal(T, a.arrays["poses"][3])
    assert rgb.shape == (480, 640, 3)
    np.testing.assert_array_equal(rgb, world.renderer.render(T).rgb)


def test_vitvs_dense_sift_with_rotation_compensation():
    # Upright dense-SIFT cannot match across a 90-degree roll: the loop only converges if
    # rotation compensation first rolls the camera back (the paper's 500 poses are harder
    # for dense-SIFT; that is measured by the benchmark, not asserted here).
    cfg = ServoConfig(method="vitvs", backbone="dense-sift", protocol="strict")
    world = World(load_scene(), cfg)
    T_start = world.T_goal @ roll(-90.0)
    T_start[:3, 3] += [0.04, -0.03, 0.05]
    res = run_one(world, 0, T_start)
    r = res.record
    assert r["rotation"]["angle_deg"] == 90.0, r["rotation"]
    assert set(r["rotation"]["scores"]) == {"0", "90", "180", "-90"}
    # the record says what the right turn was (the roll that undoes the start's) and how far
    # the chosen one is from it
    assert r["rotation"]["ideal_deg"] == pytest.approx(90.0, abs=1e-6)
    assert r["rotation"]["error_deg"] == pytest.approx(0.0, abs=1e-6)
    # the start pose plus the rolled pose, then one pose per iteration
    assert res.arrays["poses"].shape[0] == r["iterations"] + 2
    # Patch-level matches limit the precision of dense-SIFT (half a patch is about 1.7 cm at
    # 0.6 m), so only the rotation is held to the 10% criterion here; translation must shrink.
    assert r["end_error_deg"] < 0.1 * r["initial_error_deg"], r
    assert r["end_error_mm"] < 0.5 * 1000 * r["initial_error_m"], r
    off = ServoConfig(
        method="vitvs",
        backbone="dense-sift",
        rotation_compensation=False,
        max_iterations=60,
        protocol="strict",
    )
    r_off = run_one(World(load_scene(), off), 0, T_start).record
    assert r_off["rotation"] is None and r_off["end_error_deg"] > 45.0


def test_roll_is_about_the_optical_axis():
    T = roll(90.0)
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3] @ [0, 0, 1], [0, 0, 1], atol=1e-12)


def test_metrics_known_values():
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, 0, 3] = [0.0, 1.0, 2.0]
    assert path_length(T) == pytest.approx(2.0)
    ref = T.copy()
    ref[:, 1, 3] = 0.5
    assert ape_pbvs(T, ref) == pytest.approx((0.5, 0.0))
    assert ape_line(T, T[-1]) == pytest.approx((0.0, 0.0))
    recs = [
        {"converged": True, "end_error_mm": 1.0, "stop_reason": "settled", "iterations": 10},
        {"converged": True, "end_error_mm": 3.0, "stop_reason": "settled", "iterations": 20},
        {"converged": False, "end_error_mm": 99.0, "stop_reason": "diverged", "iterations": 5},
    ]
    s = summarize(recs)
    assert s["convergence_rate"] == pytest.approx(2 / 3)
    assert s["end_error_mm"] == pytest.approx((2.0, 1.0))
    assert s["stop_reasons"] == {"settled": 2, "diverged": 1}


def test_wrong_turns_counts_chosen_turns_off_the_nearest_quarter_turn():
    from vitvs_cli.summary import wrong_turns

    def rec(error_deg, converged):
        rot = None if error_deg is None else {"angle_deg": 90.0, "error_deg": error_deg}
        return {"converged": converged, "rotation": rot}

    assert wrong_turns([rec(None, True)]) is None  # no rotation compensation: nothing to judge
    recs = [rec(3.0, True), rec(44.9, False), rec(45.1, False), rec(178.0, True), rec(None, True)]
    assert wrong_turns(recs) == (2, 4, 1, 0, 0)
    older = {"converged": True, "rotation": {"angle_deg": 90.0}}  # written before error_deg
    assert wrong_turns([*recs, older, older]) == (2, 4, 1, 2, 0)
    # no decision (a featureless view): angle 0, no roll; not a wrong turn, counted apart
    flat = {"converged": False, "rotation": {"angle_deg": 0.0, "decided": False, "error_deg": 90}}
    assert wrong_turns([*recs, flat]) == (2, 4, 1, 0, 1)
    assert wrong_turns([flat]) == (0, 0, 0, 0, 1)


def test_cli_resume_shards_and_outputs(tmp_path, capsys):
    out = tmp_path / "pbvs"
    code, o, err = run(["servo-sim", "--method", "pbvs", "--poses", "2", "-o", str(out)], capsys)
    assert code == 0, err
    assert "| pbvs unperturbed [authors, bilinear] | 2 | 100.0% |" in o
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["servo"]["method"] == "pbvs" and cfg["vitvs_version"]
    assert sorted(p.name for p in (out / "traj").iterdir()) == ["run_0000.npz", "run_0001.npz"]
    code, o, err = run(["servo-sim", "--method", "pbvs", "--poses", "4", "-o", str(out)], capsys)
    assert code == 0 and "skipped 2 run(s)" in o
    assert [r["run"] for r in read_runs(out)] == [0, 1, 2, 3]
    # shards written into one directory merge to the unsharded result
    sh = tmp_path / "sharded"
    for i in range(2):
        args = ["servo-sim", "--method", "pbvs", "--poses", "4", "-o", str(sh), "--shard", f"{i}/2"]
        assert run(args, capsys)[0] == 0
    a = {r["run"]: r["end_error_mm"] for r in read_runs(out)}
    b = {r["run"]: r["end_error_mm"] for r in read_runs(sh)}
    assert a == b
    # one shard's --overwrite would delete the other's runs: refused, both logs kept
    code, _, err = run([*args[:-1], "0/2", "--overwrite"], capsys)
    assert code == 2 and "would delete the work of the other shards" in err
    assert "runs-shard1of2.jsonl" in err and len(read_runs(sh)) == 4
    # a killed run leaves a truncated last line: it is skipped and the run done again
    f = out / "runs.jsonl"
    lines = f.read_text().splitlines(keepends=True)
    f.write_text("".join(lines[:-1]) + lines[-1][:20])
    assert [r["run"] for r in read_runs(out)] == [0, 1, 2]
    code, o, _ = run(["servo-sim", "--method", "pbvs", "--poses", "4", "-o", str(out)], capsys)
    assert code == 0 and "skipped 3 run(s)" in o
    assert [r["run"] for r in read_runs(out)] == [0, 1, 2, 3]
    # a whole last line without its newline (an editor's save) is a finished run: kept
    f.write_text(f.read_text().rstrip("\n"))
    code, o, _ = run(["servo-sim", "--method", "pbvs", "--poses", "4", "-o", str(out)], capsys)
    assert code == 0 and "skipped 4 run(s)" in o
    assert [r["run"] for r in read_runs(out)] == [0, 1, 2, 3] and f.read_text().endswith("}\n")
    # a logged run whose values a summary cannot read: a one-line error, nothing appended
    lines = f.read_text().splitlines(keepends=True)
    lines[1] = json.dumps({**json.loads(lines[1]), "end_error_mm": "abc"}) + "\n"
    f.write_text("".join(lines))
    code, o, err = run(["servo-sim", "--method", "pbvs", "--poses", "5", "-o", str(out)], capsys)
    assert code == 2 and err.strip().splitlines() == [
        f"vitvs: error: {f}: line 2: end_error_mm must be a finite number >= 0 or null, got 'abc'"
    ]
    assert f.read_text() == "".join(lines)


def test_cli_orb_records_rrd(tmp_path, capsys):
    out = tmp_path / "orb"
    args = [
        "servo-sim",
        "--method",
        "orb",
        "--poses",
        "1",
        "-o",
        str(out),
        "--record",
        "all",
        "--max-iterations",
        "30",
        "--protocol",
        "strict",
        "--record-every",
        "7",
    ]
    code, o, err = run(args, capsys)
    assert code == 0, err
    assert json.loads((out / "config.json").read_text())["recording"] == {"record_every": 7}
    ents = read_entities(out / "rrd" / "run_0000.rrd")
    for e in (
        "/world/poster",
        "/world/camera",
        "/world/camera/image",
        "/world/camera/pair/lines",
        "/curves/feature_error",
        "/curves/twist/vx",
        "/world/trajectory",
        "/world/reference",  # ServoRecording.finish: the PBVS reference
        "/run/summary",  # ... and the run's record
    ):
        assert e in ents, e
    # --record-every is not part of the configuration compared on resume
    code, o, err = run([*args[:-1], "3"], capsys)
    assert code == 0 and "skipped 1 run(s)" in o, err


def test_cli_other_config_in_same_dir_is_refused(tmp_path, capsys):
    out = tmp_path / "x"
    assert run(["servo-sim", "--method", "pbvs", "--poses", "1", "-o", str(out)], capsys)[0] == 0
    code, _, err = run(
        ["servo-sim", "--method", "pbvs", "--gain", "0.1", "--poses", "1", "-o", str(out)], capsys
    )
    assert code == 2 and "another servo configuration" in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "extra,needles",
    [
        (lambda f: ["--scene", str(f / "bad.toml")], ["bad.toml"]),
        (lambda f: ["--scene", str(f / "missing.toml")], ["missing.toml"]),
        (lambda f: ["--poster", str(f / "nope.png")], ["nope.png", "file not found"]),
        (lambda f: ["--method", "vitvs", "--weights", str(f / "w.pth")], ["w.pth"]),
        (lambda f: ["--method", "magic"], ["unknown method 'magic'"]),
        (lambda f: ["--perturb", "heavy"], ["authors or clipped"]),
        (lambda f: ["--shard", "3/2"], ["--shard 3/2"]),
        (lambda f: ["--record", "some"], ["--record must be"]),
        (lambda f: ["--poses", "501"], ["--poses must be 1..500"]),
        (lambda f: ["--pose-seed", "-1"], ["--pose-seed must be in 0..4294967295, got -1"]),
        (lambda f: ["--pose-seed", str(2**32)], ["--pose-seed must be in 0..4294967295"]),
        (lambda f: ["--alpha", "0"], ["alpha must be in (0, 1]"]),
        (lambda f: ["--method", "vitvs", "--weights", "random"], ["timing benchmarks only"]),
        (lambda f: ["--scene", str(f / "badposter.toml")], ["nope.png"]),
    ],
)
def test_cli_bad_input(tmp_path, capsys, extra, needles):
    (tmp_path / "bad.toml").write_text("[camera]\nwidth = 'wide'\n")
    (tmp_path / "w.pth").write_bytes(b"garbage")
    src = (Path(__file__).parents[1] / "assets" / "scenes" / "poster.toml").read_text()
    (tmp_path / "badposter.toml").write_text(
        src.replace('# image = "poster.png"', 'image = "nope.png"')
    )
    out = tmp_path / "o"
    code, _, err = run(["servo-sim", "--method", "pbvs", "-o", str(out), *extra(tmp_path)], capsys)
    assert code == 2, err
    line = err.strip()
    assert "\n" not in line and line.startswith("vitvs: error:") and "Traceback" not in err
    for n in needles:
        assert n in line
    assert not out.exists()  # nothing written, so fixing the option needs no --overwrite


def test_record_failed_keeps_only_failed_runs(tmp_path, capsys):
    # ORB from pose 2 diverges within a few iterations; poses 0 and 1 converge.
    out = tmp_path / "orb"
    args = ["servo-sim", "--method", "orb", "--poses", "3", "-o", str(out), "--record", "failed"]
    args += ["--protocol", "strict"]
    code, _, err = run(args, capsys)
    assert code == 0, err
    recs = {r["run"]: r for r in read_runs(out)}
    failed = sorted(i for i, r in recs.items() if not r["converged"])
    assert failed == [2]
    assert sorted(p.name for p in (out / "rrd").iterdir()) == ["run_0002.rrd"]
    assert "recording_note" not in recs[2]
    assert "/world/camera" in read_entities(out / "rrd" / "run_0002.rrd")


def test_workers_give_the_same_runs_and_log_the_controller(tmp_path, capsys):
    one, two = tmp_path / "one", tmp_path / "two"
    base = ["servo-sim", "--method", "dvs", "--poses", "3", "--max-iterations", "40"]
    base += ["--protocol", "strict"]
    assert run([*base, "-o", str(one)], capsys)[0] == 0
    assert run([*base, "-o", str(two), "--workers", "2"], capsys)[0] == 0
    a = {r["run"]: (r["iterations"], r["end_error_mm"]) for r in read_runs(one)}
    b = {r["run"]: (r["iterations"], r["end_error_mm"]) for r in read_runs(two)}
    assert a.keys() == b.keys() == {0, 1, 2}
    for k in a:
        assert a[k][0] == b[k][0] and a[k][1] == pytest.approx(b[k][1], rel=1e-6)
    cfg = json.loads((two / "config.json").read_text())
    # the DVS controller really runs with the servo-sim options it logs
    assert cfg["controller"]["controller"]["gain"] == cfg["servo"]["dvs_gain"] == 1.0
    assert cfg["controller"]["controller"]["alpha"] == cfg["servo"]["alpha"]
    assert cfg["threads"] == {"torch": 1, "workers": 2}


def test_pair_selection_is_seeded_per_run():
    cfg = ServoConfig(method="vitvs", backbone="dense-sift", max_iterations=1, protocol="strict")
    world = World(load_scene(), cfg)
    frame = world.renderer.render(start_poses(cfg, 1)[0])
    picks = []
    for run_id in (0, 1, 0):
        ctrl = world.controller(run_id)
        picks.append(ctrl.match(frame.rgb).desired_px)
    np.testing.assert_array_equal(picks[0], picks[2])
    assert not np.array_equal(picks[0], picks[1])


def test_a_resumed_directory_must_hold_the_same_controller(tmp_path):
    # The controller section (backbone description, weights file) is compared too: a resumed
    # directory can never mix two weights files under one "servo" section.
    import pytest as _pytest

    from vitvs_cli.errors import InputFileError
    from vitvs_cli.runs import prepare_dir

    base = {"scene": {"a": 1}, "servo": {"method": "vitvs"}, "poses": {"n": 2}}
    a = {**base, "controller": {"features": {"weights": "/w/a.pth"}}}
    b = {**base, "controller": {"features": {"weights": "/w/b.pth"}}}
    keys = ("scene", "servo", "controller")
    prepare_dir(tmp_path, a, False, keys, extend="poses")
    prepare_dir(tmp_path, a, False, keys, extend="poses")  # the same: fine
    with _pytest.raises(InputFileError, match="another controller configuration"):
        prepare_dir(tmp_path, b, False, keys, extend="poses")


def test_servo_config_nests_the_controller_config():
    from vitvs_cli.config import ViTVSConfig

    cfg = ServoConfig(method="vitvs", backbone="dense-sift", alpha=0.5, seed=3, protocol="strict")
    assert cfg.controller == ViTVSConfig(backbone="dense-sift", alpha=0.5, seed=3).resolved()
    assert cfg.controller.refine == "local"  # the default, spelled out for config.json
    assert ServoConfig(method="orb").controller.refine == "none"  # nothing to refine
    assert ServoConfig(method="pbvs").controller.refine == "none"
    assert cfg.seed == 3
    flat = cfg.to_dict()
    assert flat["alpha"] == 0.5 and "controller" not in flat
    assert ServoConfig.from_dict(flat) == cfg
    assert ServoConfig(method="orb").controller.backbone == "orb"
    authors = ServoConfig(method="vitvs", backbone="dense-sift", alpha=0.5)
    assert ServoConfig.from_dict(authors.to_dict()) == authors
    with pytest.raises(Exception, match="unknown option"):
        ServoConfig.from_dict({**flat, "nope": 1})


def test_stop_rule_lost_before_settled_and_counts_reset():
    from vitvs_cli.runs import StopRule

    rule = StopRule(settle_velocity=0.1, settle_window=2, lost_window=2)
    calm, fast = np.zeros(6), np.full(6, 1.0)
    assert rule.update(True, calm) is None  # calm 1
    assert rule.update(True, fast) is None  # calm back to 0
    assert rule.update(False, calm) is None  # lost 1 (a lost step is never calm)
    assert rule.update(True, calm) is None  # lost 0, calm 1
    assert rule.update(True, calm) == "settled"
    rule = StopRule(0.1, 2, 2)
    rule.update(False, calm)
    assert rule.update(False, calm) == "lost"


def test_the_record_of_a_run_has_the_fields_of_its_schema():
    from vitvs_cli.records import ServoRunRecord

    cfg = ServoConfig(method="pbvs", max_iterations=5, protocol="strict")
    world = World(load_scene(), cfg)
    rec = run_one(world, 0, start_poses(cfg, 1)[0]).record
    assert isinstance(rec, ServoRunRecord)
    d = rec.to_dict()
    assert set(d) == set(ServoRunRecord.required()) | {"lowest_error_mm", "lowest_error_deg"}
    assert json.loads(json.dumps(d))["run"] == 0
    # the lowest errors after any step: PBVS comes closer at every step, so the last is lowest
    assert d["lowest_error_mm"] == pytest.approx(d["end_error_mm"])
    assert d["lowest_error_deg"] == pytest.approx(d["end_error_deg"])


def test_lowest_errors_are_the_smallest_after_any_step_each_on_its_own():
    from vitvs_cli.sim.metrics import run_metrics

    goal = np.eye(4)
    poses = np.repeat(np.eye(4)[None], 4, axis=0)
    poses[:, 0, 3] = [0.5, 0.1, 0.02, 0.04]  # the start, then three steps: 20 mm, then 40
    poses[1, :3, :3] = _rot_z(3.0)  # rotation lowest at the last step, translation at the second
    poses[2, :3, :3] = _rot_z(2.0)
    poses[3, :3, :3] = _rot_z(1.0)
    m = run_metrics(poses, goal, None, "authors")
    assert m["lowest_error_mm"] == pytest.approx(20.0) and m["end_error_mm"] == pytest.approx(40.0)
    assert m["lowest_error_deg"] == pytest.approx(1.0)
    # with a rolled start at index 1 (skip=1) the start's own errors never count
    assert run_metrics(poses[[0, 2, 1, 3]], goal, None, "authors", skip=1)["lowest_error_mm"] == (
        pytest.approx(40.0)
    )
    assert run_metrics(poses[:1], goal, None, "line")["lowest_error_mm"] is None  # no step


def _rot_z(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


# --protocol authors | strict inside the loop --------------------------------------------------
def test_authors_protocol_never_stops_before_300_strict_stops_when_settled():
    # PBVS converges in well under 300 iterations: strict stops "settled" there; the authors'
    # rules may not stop before iteration 300 (here the limit), then judge the 90% test.
    poses = start_poses(ServoConfig(method="pbvs"), 2)
    for run_id in (0, 1):
        strict = ServoConfig(method="pbvs", protocol="strict")
        r = run_one(World(load_scene(), strict), run_id, poses[run_id]).record
        assert r["stop_reason"] == "settled" and r["iterations"] < 300 and r["converged"]
        authors = ServoConfig(method="pbvs", max_iterations=300)
        res = run_one(World(load_scene(), authors), run_id, poses[run_id])
        a = res.record
        assert (a["stop_reason"], a["iterations"], a["converged"]) == ("max_iterations", 300, True)
        assert a["label"] == "pbvs unperturbed [authors, bilinear]"
        assert res.arrays["twists"].shape == (300, 6)


def test_authors_classical_divergence_stops_before_300():
    # A start pose from which ORB runs away: under the authors' rules the classical methods
    # abort at 5x the initial translation error from the first iteration on (no 300 gate).
    from vitvs_cli.geometry import make_T

    cfg = ServoConfig(method="orb", max_iterations=300, gain=8.0)  # an unstable gain
    world = World(load_scene(), cfg)
    T_start = world.T_goal @ make_T(np.eye(3), np.array([0.03, 0.0, 0.0]))
    r = run_one(world, 0, T_start).record
    assert r["stop_reason"] == "diverged" and r["iterations"] < 300 and not r["converged"], r


def test_authors_controller_options_and_config_json(tmp_path, capsys):
    cfg = ServoConfig(method="orb")
    c = cfg.controller
    assert (c.ema_start, c.round_pixels, c.unknown_depth_m, c.features) == (
        "first",
        True,
        100.0,
        "authors",
    )
    strict = ServoConfig(method="orb", protocol="strict").controller
    assert (strict.ema_start, strict.round_pixels, strict.features) == ("zero", False, "opencv")
    assert World(load_scene(), cfg).describe()["features"]["max_features"] == 1000
    out = tmp_path / "p"
    code, _, err = run(["servo-sim", "--method", "pbvs", "--poses", "1", "-o", str(out)], capsys)
    assert code == 0, err
    conf = json.loads((out / "config.json").read_text())
    assert conf["servo"]["protocol"] == "authors" and conf["servo"]["texture_filter"] == "bilinear"
    assert conf["protocol"]["min_iterations"] == 300 and conf["protocol"]["family"] == "classical"
    # the same directory under the other protocol is another configuration
    code, _, err = run(
        ["servo-sim", "--method", "pbvs", "--poses", "1", "-o", str(out), "--protocol", "strict"],
        capsys,
    )
    assert code == 2 and "another servo configuration" in err


@pytest.mark.parametrize(
    "extra,needle",
    [
        (["--protocol", "gazebo"], "--protocol must be one of authors, strict"),
        (["--texture-filter", "cubic"], "--texture-filter must be one of bilinear, mipmap"),
        (["--max-iterations", "40"], "protocol authors: --max-iterations must be >= 300"),
        (["--record-every", "0"], "--record-every must be an integer >= 1"),
    ],
)
def test_cli_bad_protocol_options(tmp_path, capsys, extra, needle):
    out = tmp_path / "o"
    code, _, err = run(["servo-sim", "--method", "pbvs", "-o", str(out), *extra], capsys)
    assert code == 2 and needle in err and "\n" not in err.strip(), err
    assert not out.exists()


def test_authors_perturbation_is_the_authors_stream_generated_once(tmp_path):
    from vitvs_cli.sim.perturb import AuthorsTextures

    cfg = ServoConfig(method="orb", perturb="clipped", max_iterations=300)
    world = World(load_scene(), cfg)
    stream = world.authors_textures()
    assert world.authors_textures() is stream  # once per process
    ref = AuthorsTextures(world.texture, mode="clipped")
    np.testing.assert_array_equal(stream.get(3), ref.get(3))  # the authors' texture 4
    assert not np.array_equal(stream.get(3), stream.get(2))
    from vitvs_cli.sim.servo_run import ServoExperiment

    p = ServoExperiment(load_scene(), cfg, 2).resolved_config()["perturbation"]
    assert p["mode"] == "clipped" and p["seed"] == 489 and p["texture_of_run"].startswith("run + 1")
    strict = ServoExperiment(load_scene(), cfg.replace(protocol="strict"), 2).resolved_config()
    assert strict["perturbation"]["source"].startswith("per-run seed")


def test_authors_rotation_compensation_rolls_the_camera_and_renders_each_view():
    from vitvs_cli.rotation import paper_score
    from vitvs_cli.sim.servo_run import ROLL_SCORING_PAIRS, compensate_by_roll

    cfg = ServoConfig(method="vitvs", backbone="dense-sift", rotation_score="paper")
    world = World(load_scene(), cfg)
    T = world.T_goal @ roll(-90.0)
    T[:3, 3] += [0.04, -0.03, 0.05]
    res = compensate_by_roll(world, world.renderer, T, seed=5)
    assert res.decided and res.angle_deg == 90.0, res.scores
    assert set(res.scores) == {0.0, 90.0, 180.0, -90.0} and res.score == "paper"
    assert all(len(m) > ROLL_SCORING_PAIRS for m in res.matches.values())  # all best buddies
    # each candidate is the view rendered at the rolled pose (not a rotated image), scored by
    # the mean similarity of K = 48 of its pairs drawn with the run's seed
    view = world.renderer.render(T @ roll(180.0)).rgb
    pairs = world.roll_candidates().match_angles(view, [0.0])[0.0]
    assert len(pairs) == len(res.matches[180.0])
    assert res.scores[180.0] == paper_score(pairs, ROLL_SCORING_PAIRS, "random", 5)
    assert world.controller(0).config.num_pairs == 24  # the run itself keeps K = 24


def test_report_keeps_two_protocols_apart(tmp_path, capsys):
    from vitvs_cli.report.inputs import group_runs, read_run_dir

    dirs = []
    for p in ("authors", "strict"):
        out = tmp_path / p
        args = ["servo-sim", "--method", "pbvs", "--poses", "1", "-o", str(out), "--protocol", p]
        assert run(args, capsys)[0] == 0
        dirs.append(out)
    notes: list[str] = []
    groups = group_runs([read_run_dir(d, notes) for d in dirs], notes)
    assert len(groups) == 2
    assert sorted(g.servo["protocol"] for g in groups) == ["authors", "strict"]
    assert all(len(g.records) == 1 for g in groups)
    assert len({g.label for g in groups}) == 2


def test_perturbed_run_records_name_their_texture_and_its_wrapped_share(tmp_path, capsys):
    """Each perturbed record says which texture it saw (the authors' 1-based number, or the
    strict protocol's seed) and the share of texels the 8-bit cast wrapped; unperturbed: none."""
    from vitvs_cli.sim.perturb import AuthorsTextures, out_of_range_fraction, perturb_float

    def records(*extra):  # ORB: a method that sees the texture (pbvs refuses --perturb)
        out = tmp_path / "_".join(extra)
        argv = ["servo-sim", "--method", "orb", "--poses", "2", "--record", "none", "-o", str(out)]
        if "strict" in extra:
            argv += ["--max-iterations", "2"]
        else:
            argv += ["--max-iterations", "300"]  # the earliest stop the authors' rules allow
        code, _, err = run([*argv, *extra], capsys)
        assert code == 0, err
        return [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]

    texture = World(load_scene(), ServoConfig(method="pbvs")).texture
    stream = AuthorsTextures(texture, mode="authors")
    recs = sorted(records("--perturb", "authors"), key=lambda r: r["run"])
    assert [r["perturb_texture"] for r in recs] == [1, 2] and recs[0]["perturb_seed"] is None
    assert [r["perturb_wrapped_fraction"] for r in recs] == [
        stream.get_detailed(k)[1] for k in (0, 1)
    ]
    assert 0 < recs[0]["perturb_wrapped_fraction"] < 1
    strict = records("--perturb", "clipped", "--protocol", "strict")
    for r in strict:
        img, _ = perturb_float(texture, r["perturb_seed"])
        assert "perturb_texture" not in r
        assert r["perturb_wrapped_fraction"] == out_of_range_fraction(img)
    plain = records("--protocol", "strict")
    assert all("perturb_wrapped_fraction" not in r for r in plain)
    assert all("rolled_start_error_m" not in r for r in recs + strict + plain)  # no roll


def _at(x: float, yaw_deg: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    T[0, 3] = x
    return T


def test_the_authors_ruler_walks_the_line_in_as_many_steps_as_the_run():
    goal = _at(0.0)
    # a straight walk at constant speed from the first recorded pose: APE 0, ratio 1
    walk = np.stack([_at(x) for x in np.linspace(0.4, 0.0, 5)])
    assert authors_ruler(walk, goal) == pytest.approx((0.0, 0.0, 1.0))
    # at the goal after one step and staying: the line point i/4 of the way is 0.75, 0.5,
    # 0.25 of the 0.4 m off -> APE (0 + 0.3 + 0.2 + 0.1 + 0) / 5 = 0.12 m; the path is straight
    jump = np.stack([_at(0.4), *[_at(0.0)] * 4])
    assert authors_ruler(jump, goal) == pytest.approx((0.12, 0.0, 1.0))
    # jitter of 1 cm at the goal after it adds its path: (0.4 + 3 * 0.01) / 0.4
    jitter = np.stack([_at(0.4), _at(0.0), _at(0.01), _at(0.0), _at(0.01)])
    assert authors_ruler(jitter, goal)[2] == pytest.approx(0.43 / 0.4)
    # rotation: 90 deg off at the first pose, at the goal after: the nlerp of the quaternions
    # at t = i / 2 is 2 atan2((1 - t) sin 45, (1 - t) cos 45 + t) from the goal (90, 45, 0
    # deg), so the poses are 0, 45 and 0 deg off it
    turn = np.stack([_at(0.0, 90.0), _at(0.0), _at(0.0)])
    t = np.array([0.0, 0.5, 1.0])
    s45 = np.sin(np.pi / 4)
    ref = 2 * np.arctan2((1 - t) * s45, (1 - t) * s45 + t)
    want = np.mean(np.abs(ref - np.radians([90.0, 0.0, 0.0])))
    ape_t, ape_r, _ = authors_ruler(turn, goal)
    assert ape_t == 0.0 and ape_r == pytest.approx(want)
    assert np.isnan(authors_ruler(walk[:0], goal)).all()


def test_run_metrics_with_the_authors_ruler_starts_after_the_first_step():
    goal = _at(0.0)
    poses = np.stack([_at(0.5), _at(0.4), *[_at(0.0)] * 4])  # start, after step 1, ...
    m = run_metrics(poses, goal, None, "authors")
    assert m["ape_cm"] == pytest.approx(100 * 0.12) and m["length_ratio"] == pytest.approx(1.0)
    assert m["path_length_m"] == pytest.approx(0.5)  # the whole path
    rolled = np.stack([_at(0.5), *poses])  # rotation compensation's rolled start: skip 1
    assert run_metrics(rolled, goal, None, "authors", skip=1)["ape_cm"] == pytest.approx(12.0)


def test_each_protocol_has_its_ruler_and_the_label_names_another():
    assert ServoConfig(protocol="authors").ape_reference == "authors"
    assert ServoConfig(protocol="strict").ape_reference == "pbvs"
    other = ServoConfig(protocol="authors", ape_reference="pbvs", method="orb")
    assert other.label.endswith("[authors, bilinear, ape pbvs]")
    assert ServoConfig(method="orb").label.endswith("[authors, bilinear]")
    with pytest.raises(ConfigError, match="--ape-reference must be one of authors, pbvs, line"):
        ServoConfig(ape_reference="geodesic")


def test_a_resumed_directory_compares_the_poster_by_its_content(tmp_path, capsys):
    # config.json records the SHA-256 of the poster's pixels beside its path: the same image
    # in another folder and encoded anew resumes (the finished run is not run again), a
    # changed image is refused, and a directory written before the hash was recorded resumes
    # by the path as it did.
    import cv2

    from vitvs_cli.textures import poster

    img = poster(0)[::4, ::4]
    first, moved = tmp_path / "a" / "p.png", tmp_path / "b" / "p.png"
    for f in (first, moved):
        f.parent.mkdir()
        cv2.imwrite(str(f), img[:, :, ::-1])
    out = tmp_path / "o"
    argv = ["servo-sim", "--method", "pbvs", "--protocol", "strict", "--max-iterations", "2"]
    argv += ["--poses", "1", "--record", "none", "--no-progress", "-o", str(out)]
    code, _, err = run([*argv, "--poster", str(first)], capsys)
    assert code == 0, err
    conf = json.loads((out / "config.json").read_text())
    assert len(conf["scene"]["poster_image_sha256"]) == 64
    log = (out / "runs.jsonl").read_text()
    cv2.imwrite(str(moved), img[:, :, ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 0])  # other bytes
    assert moved.read_bytes() != first.read_bytes()
    code, _, err = run([*argv, "--poster", str(moved)], capsys)
    assert code == 0, err
    assert (out / "runs.jsonl").read_text() == log  # nothing run again
    cv2.imwrite(str(first), 255 - img[:, :, ::-1])  # the same path, another image
    code, _, err = run([*argv, "--poster", str(first)], capsys)
    assert code == 2 and "another scene configuration" in err and "poster_image_sha256" in err
    code, _, err = run([*argv, "--poster", str(moved)], capsys)  # the first image, elsewhere
    assert code == 0, err
    del conf["scene"]["poster_image_sha256"]  # as written before hashes were recorded
    (out / "config.json").write_text(json.dumps(conf))
    code, _, err = run([*argv, "--poster", str(first)], capsys)  # by the path: accepted
    assert code == 0, err
    code, _, err = run([*argv, "--poster", str(moved)], capsys)
    assert code == 2 and "scene.poster_image:" in err
    code, _, err = run([*argv[:-2], "-o", str(tmp_path / "builtin")], capsys)
    code, _, err = run(
        [*argv[:-2], "-o", str(tmp_path / "builtin"), "--poster", str(first)], capsys
    )
    assert code == 2 and "scene.poster_image: null here" in err  # the built-in poster was run


def test_flags_reach_config_json_and_an_empty_shard_prints_no_rate(tmp_path, capsys):
    # One pose over two shards: shard 1 has no run. Its config.json still holds every flag
    # as given, and the summary shows no convergence rate (not "nan%").
    out = tmp_path / "s"
    argv = ["servo-sim", "--backbone", "dense-sift", "--refine", "local", "--no-progress"]
    argv += ["--refine-option", "lk_window=9", "--rotation-score", "geometric"]
    code, printed, err = run([*argv, "--poses", "1", "--shard", "1/2", "-o", str(out)], capsys)
    assert code == 0, err
    ctl = json.loads((out / "config.json").read_text())["controller"]["controller"]
    assert (ctl["refine"], ctl["refine_options"], ctl["rotation_score"]) == (
        "local",
        {"lk_window": 9},
        "geometric",
    )
    row = next(ln for ln in printed.splitlines() if ln.startswith("| vitvs"))
    assert row.split("|")[2:4] == [" 0 ", " - "] and "nan" not in printed


def test_a_directory_written_before_an_option_existed_resumes_and_reports_as_one_row(
    tmp_path, capsys
):
    """config.ADDED_OPTIONS: a config.json without an option added since (here the fine roll)
    ran with its old behaviour, so it resumes, merges in report, and is refused only when the
    option is asked for (or is the default now: the fine roll of vitvs on a dense backbone)."""
    from vitvs_cli.config import ADDED_OPTIONS
    from vitvs_cli.report.inputs import group_runs, read_run_dir

    out = tmp_path / "old"
    args = ["servo-sim", "--method", "pbvs", "--poses", "1", "-o", str(out)]
    assert run(args, capsys)[0] == 0
    cfg_file = out / "config.json"
    conf = json.loads(cfg_file.read_text())

    def drop(d):  # as an older vitvs wrote it
        if isinstance(d, dict):
            return {k: drop(v) for k, v in d.items() if k not in ADDED_OPTIONS}
        return d

    old = drop(conf)
    assert old != conf and "rotation_fine" not in json.dumps(old)
    cfg_file.write_text(json.dumps(old))
    code, o, err = run([*args[:-3], "2", "-o", str(out)], capsys)  # resumed: one run more
    assert code == 0 and "skipped 1 run(s)" in o, err
    new = tmp_path / "new"
    assert run([*args[:-1], str(new)], capsys)[0] == 0
    notes: list[str] = []
    groups = group_runs([read_run_dir(out, notes), read_run_dir(new, notes)], notes)
    assert len(groups) == 1 and len(groups[0].dirs) == 2
    code, _, err = run([*args, "--rotation-fine"], capsys)  # asked for: refused (pbvs: never)
    assert code == 2 and "--rotation-fine rolls after rotation compensation" in err
    # vitvs on a dense backbone rolls finely by default: an old directory of it resumes only
    # where the old behaviour is asked for
    out = tmp_path / "old_vitvs"
    args = ["servo-sim", "--backbone", "dense-sift", "--refine", "none", "--protocol", "strict"]
    args += ["--max-iterations", "2", "--record", "none", "--poses", "1", "-o", str(out)]
    assert run([*args, "--no-rotation-fine"], capsys)[0] == 0
    (out / "config.json").write_text(
        json.dumps(drop(json.loads((out / "config.json").read_text())))
    )
    code, _, err = run(args, capsys)
    assert code == 2 and "rotation_fine: false here, true asked" in err
    code, o, err = run([*args[:-3], "2", "-o", str(out), "--no-rotation-fine"], capsys)
    assert code == 0 and "skipped 1 run(s)" in o, err


@pytest.mark.parametrize("protocol", ["authors", "strict"])
def test_fine_roll_rolls_the_start_by_the_fitted_residual_too(protocol):
    from vitvs_cli.geometry import closest_roll_deg
    from vitvs_cli.sim.servo_run import compensate_by_roll

    T_goal = load_scene().T_world_desired
    T = T_goal @ roll(-112.0)  # a quarter turn and 22 deg
    T[:3, 3] += [0.03, -0.02, 0.05]
    kw = dict(backbone="dense-sift", refine="none", rotation_fine=True, protocol=protocol)
    if protocol == "authors":  # the decision alone (a run is at least 300 iterations)
        world = World(load_scene(), ServoConfig(**kw))
        res = compensate_by_roll(world, world.renderer, T, 0)
        assert res.angle_deg == 90.0 and res.fine["kept"]
        assert abs(closest_roll_deg(T @ roll(res.roll_deg), T_goal)) < 4.0
        return
    world = World(load_scene(), ServoConfig(**kw, max_iterations=2))
    r = run_one(world, 0, T).record
    rot = r["rotation"]
    assert rot["angle_deg"] == 90.0 and rot["error_deg"] > 15.0 and rot["fine"]["kept"]
    assert rot["roll_deg"] == 90.0 + rot["fine"]["residual_deg"]
    assert rot["roll_error_deg"] < 4.0 and "fine roll" in r["label"]
    # the rolled start's errors are recorded (what --protocol authors judges convergence by)
    from vitvs_cli.geometry import pose_error

    t0, r0 = pose_error(T @ roll(rot["roll_deg"]), T_goal)
    assert r["rolled_start_error_m"] == pytest.approx(t0, abs=1e-12)
    assert r["rolled_start_error_deg"] == pytest.approx(np.degrees(r0), abs=1e-9)
    assert r["rolled_start_error_deg"] < r["initial_error_deg"] - 80.0  # the quarter turn

"""grasp-sim: camera model, Jacobian control, generated objects, scene files, trials, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vitvs_cli.errors import InputFileError
from vitvs_cli.geometry import invert, se3_log

pytest.importorskip("pybullet")

from vitvs_cli.sim.grasp import objects  # noqa: E402
from vitvs_cli.sim.grasp.scene import (  # noqa: E402
    SCENE_FILES,
    default_scene,
    load_grasp_scene,
    looking_down,
    planar_pose,
)
from vitvs_cli.sim.grasp.trial import GraspConfig, Session, TrialSpec, run_trial  # noqa: E402
from vitvs_cli.sim.grasp.world import World, projection_matrix  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def object_cache(tmp_path_factory):
    """Generated instances go to a fresh cache: the tests see what the generator makes now."""
    import torch

    mp = pytest.MonkeyPatch()
    mp.setenv("VITVS_CACHE_DIR", str(tmp_path_factory.mktemp("vitvs_cache")))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as grasp-sim runs (see run_trials): small grids, pybullet beside
    yield
    torch.set_num_threads(threads)
    mp.undo()


@pytest.fixture(scope="module")
def world():
    w = World(default_scene("grasp").select(instances=["mug", "car_red"]), renderer="tiny")
    yield w
    w.close()


# Camera ---------------------------------------------------------------------------------------
def test_projection_puts_points_where_the_intrinsics_say(world):
    """A 2 cm cube's image centroid lands on the pinhole projection of its centre."""
    p, c = world.p, world.client
    half = [0.01] * 3
    vis = p.createVisualShape(
        p.GEOM_BOX, halfExtents=half, rgbaColor=[1, 0, 0, 1], physicsClientId=c
    )
    centre = np.array([0.62, 0.07, 0.05])
    uid = p.createMultiBody(0.0, -1, vis, centre.tolist(), physicsClientId=c)
    try:
        T = looking_down((0.55, 0.0, 0.45), 25.0)
        T[:3, :3] = T[:3, :3] @ _rot_x(10.0)  # a little tilt as well
        f = world.render(T)
        v, u = np.nonzero(f.seg == uid)
        assert len(u) > 30
        expect = world.K.project((invert(T) @ np.append(centre, 1.0))[:3])[0]
        np.testing.assert_allclose([u.mean(), v.mean()], expect, atol=1.0)
        # metric depth: the cube's top face is 0.45 - 0.06 = 0.39 m away along the optical axis
        # at the top face's centre for a camera looking straight down
        f2 = world.render(looking_down((*centre[:2], 0.45), 0.0))
        uc, vc = world.K.project(np.array([[0.0, 0.0, 0.39]]))[0]
        assert f2.depth[int(round(vc)), int(round(uc))] == pytest.approx(0.39, abs=1e-3)
    finally:
        p.removeBody(uid, physicsClientId=c)


def _rot_x(deg):
    a = np.deg2rad(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def test_depth_of_the_table_plane_is_z_along_the_optical_axis(world):
    T = looking_down((0.4, 0.1, 0.5), 0.0)
    T[:3, :3] = T[:3, :3] @ _rot_x(20.0)
    f = world.render(T)
    K = world.K
    for u, v in ((40, 30), (160, 120), (300, 220)):
        ray = invert(T)[:3, :3].T @ np.array([(u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0])
        s = -T[2, 3] / ray[2]  # world point T_c + s * ray_world on z = 0, Z = s (ray z = 1)
        assert f.depth[v, u] == pytest.approx(s, rel=2e-3), (u, v)
    assert f.seg[120, 160] == world.table


def test_projection_matrix_centre_and_edges():
    from vitvs_cli.camera import Intrinsics

    K = Intrinsics(100.0, 100.0, 49.5, 39.5, 100, 80)
    P = projection_matrix(K, 0.1, 10.0)
    for u, v in ((49.5, 39.5), (-0.5, -0.5), (99.5, 79.5)):
        X = np.array([(u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0]) * 2.0
        clip = P @ np.array([X[0], -X[1], -X[2], 1.0])  # OpenGL eye frame
        ndc = clip[:2] / clip[3]
        np.testing.assert_allclose(
            ndc, [2 * (u + 0.5) / 100 - 1, 1 - 2 * (v + 0.5) / 80], atol=1e-12
        )


# Control ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "twist",
    [
        [0.05, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, -0.03, 0.04, 0.0, 0.0, 0.2],
        [0.02, -0.02, 0.03, 0.1, -0.1, 0.3],
    ],
)
def test_camera_moves_as_commanded(world, twist):
    """Camera twist -> adjoint -> DLS on pybullet's Jacobian: one 0.05 s step within 5%."""
    from vitvs_cli.sim.grasp.robot import HAND

    r = world.robot
    T_goal = looking_down((0.5, 0.0, 0.45), 10.0)
    q, et, _ = r.solve_ik(T_goal @ invert(r.T_hand_cam), HAND)
    assert et < 1e-4
    world.wait(0.1)
    world.apply_camera_twist(np.array(twist), 0.05)  # the arm gets moving
    T0 = r.camera_pose()
    world.apply_camera_twist(np.array(twist), 0.05)
    moved = se3_log(invert(T0) @ r.camera_pose()) / 0.05
    err = np.linalg.norm(moved - twist) / np.linalg.norm(twist)
    assert err < 0.05, (moved, err)


def test_joint_limits_are_respected():
    from vitvs_cli.sim.grasp.robot import joint_velocities

    J = np.eye(6, 7)
    q = np.zeros(7)
    lower, upper = -np.ones(7), np.ones(7)
    q[0] = 0.99  # joint 0 at its upper limit: asked to go further up, it stays
    qd = joint_velocities(
        J, np.array([1.0, 0, 0, 0, 0, 0]), q, lower, upper, np.full(7, 2.0), 0.1, 0.01, 0.05
    )
    assert qd[0] == 0.0
    qd = joint_velocities(
        J, np.array([-1.0, 0, 0, 0, 0, 0]), q, lower, upper, np.full(7, 2.0), 0.1, 0.01, 0.05
    )
    assert qd[0] < -0.9  # away from the limit is fine


# Objects ------------------------------------------------------------------------------------
def test_generated_instances_load_with_collision_shapes(tmp_path):
    import pybullet as p

    from vitvs_cli.sim.grasp.world import quiet_stdout

    paths = objects.generate_all(tmp_path)
    assert sum(f.stat().st_size for f in tmp_path.iterdir()) < 400_000
    with quiet_stdout():
        c = p.connect(p.DIRECT)
    try:
        for path in paths:
            uid = p.loadURDF(str(path), [0, 0, 0], physicsClientId=c)
            assert p.getCollisionShapeData(uid, -1, physicsClientId=c), path
            assert p.getVisualShapeData(uid, physicsClientId=c), path
            lo, hi = p.getAABB(uid, -1, physicsClientId=c)
            assert 0.03 < hi[0] - lo[0] < 0.2 and 0.02 < hi[2] - lo[2] < 0.15, (path, lo, hi)
            # the collision has several convex parts: a ray down a mug's axis reaches its bottom
            if path.stem.startswith("mug"):
                hit = p.rayTest([0, 0, 0.5], [0, 0, -0.1], physicsClientId=c)[0]
                assert hit[0] == uid and hit[3][2] < 0.02, (path, hit)
            p.removeBody(uid, physicsClientId=c)
    finally:
        p.disconnect(physicsClientId=c)
    cat = objects.catalogue()
    for category in ("mug", "car", "shoe", "box"):
        assert sum(i.category == category for i in cat.values()) >= 3


# Scene files --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda s: s.replace("[physics]", "[physic]"),
            r"unknown section\(s\) physic \(did you mean physics\?\)",
        ),
        (
            lambda s: s.replace("gain = 0.6", "gain = 0.6\ngian = 1"),
            r"unknown key\(s\) control.gian \(did you mean control.gain\?\)",
        ),
        (lambda s: s.replace("gain = 0.6", 'gain = "fast"'), r"control.gain: expected a number"),
        (lambda s: s.replace("gain = 0.6", "gain = -1.0"), r"control.gain: must be > 0"),
        (lambda s: s.replace("width = 320", ""), r"missing key camera.width"),
        (lambda s: s.replace('"mug_black", ', '"mug_purple", '), r"unknown object instance"),
        (lambda s: s.replace('"car_blue", ', '"shoe_blue", '), r"categories.car: 'shoe_blue'"),
        (
            lambda s: s.replace("mount_xyz_m = [0.07, 0.0, 0.04]", "mount_xyz_m = [0.07]"),
            r"mount_xyz_m: expected a list of 3",
        ),
        (
            lambda s: s.replace("period_s = 0.05", "period_s = 0.051"),
            r"control.period_s: must be a whole number",
        ),
        (lambda s: s + "\n[[oops", r"not valid TOML"),
        (
            lambda s: s.replace('local_method = "lk"', 'local_method = "lk"\nlocal_methd = 1'),
            r"unknown key\(s\) refine.local_methd \(did you mean refine.local_method\?\)",
        ),
        (
            lambda s: s.replace('local_method = "lk"', 'local_method = "sad"'),
            r"\[refine\] unknown local_method .sad.; expected one of lk, ncc",
        ),
        (
            lambda s: s.replace('local_method = "lk"', 'mode = "local"'),
            r"refine.mode: the mode is --refine MODE",
        ),
    ],
)
def test_bad_scene_files_give_one_line_errors(tmp_path, edit, message):
    path = tmp_path / "scene.toml"
    path.write_text(edit(SCENE_FILES["grasp"].read_text()))
    with pytest.raises(InputFileError, match=message) as e:
        load_grasp_scene(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_scene_defaults_are_the_papers():
    for task in ("grasp", "box"):
        s = default_scene(task)
        assert s.features["beta"] == 2 and s.features["input_size"] == 224
    box = default_scene("box")
    assert sum(sum(c.trials) for c in box.categories) == 20
    assert (box.base_offset.xy_m, box.base_offset.yaw_deg) == (0.10, 5.0)
    assert box.base_offset["xy_m"] == 0.10  # the key form world.py and record.py read


def test_scene_sections_are_typed_frozen_dataclasses_with_the_schema_keys():
    import dataclasses

    from vitvs_cli.sim.grasp.scene import _SCHEMA, SECTION_TYPES, Control

    sc = default_scene("grasp")
    for name, cls in SECTION_TYPES.items():  # the classes and the file format cannot drift
        assert cls.keys() == tuple(_SCHEMA[name][1]), name
    assert isinstance(sc.control, Control) and sc.control.period_s == 0.05
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.control.gain = 1.0
    s2 = sc.with_overrides("control", max_iterations=7)
    assert s2.control.max_iterations == 7 and sc.control.max_iterations == 400
    with pytest.raises(KeyError):
        sc.control["period"]
    with pytest.raises(Exception, match="unknown key"):
        sc.with_overrides("control", period=1.0)
    assert sc.to_dict()["control"]["period_s"] == 0.05  # config.json keeps plain JSON
    json.dumps(sc.to_dict())


# Trials -------------------------------------------------------------------------------------
def _close_start(scene):
    """A CI-sized grasp: the object near the reference pose, the camera near the desired one."""
    s = scene.with_overrides("placement", x_m=(0.49, 0.51), y_m=(-0.02, 0.02), yaw_deg=(-8.0, 8.0))
    s = s.with_overrides("start", camera_xyz_m=(0.53, 0.03, 0.36), camera_yaw_deg=6.0)
    return s.with_overrides("control", max_iterations=150)


def test_same_instance_grasp_with_dense_sift_converges_and_lifts():
    scene = _close_start(default_scene("grasp").select(instances=["car_red"]).with_trials(1))
    cfg = GraspConfig.for_scene(scene, backbone="dense-sift", renderer="tiny", refine="none")
    session = Session(scene, cfg)  # the paper's method: the coarse pairs
    try:
        r = run_trial(session, TrialSpec(0, "car", "car_red", 0)).record
    finally:
        session.world.close()
    assert r["servo_stop_reason"] == "settled", r
    # dense-sift matches patch centres (a patch is 2 cm of the table at the desired view), so
    # the servo stops within about half a patch: errors must shrink, not vanish
    assert r["end_error_mm"] < 0.25 * 1000 * r["initial_error_m"], r
    assert r["end_error_deg"] < 0.5 * r["initial_error_deg"], r
    assert r["rotation"]["angle_deg"] == 0.0
    assert r["success"] and r["failure_reason"] is None, r
    assert r["lift_height_m"] > 0.10


def test_box_lifting_with_a_base_offset():
    scene = default_scene("box").select(instances=["box"]).with_trials(1)
    cfg = GraspConfig.for_scene(scene, backbone="dense-sift", renderer="tiny", refine="none")
    session = Session(scene, cfg)
    try:
        res = run_trial(session, TrialSpec(0, "box", "box", 0))
    finally:
        session.world.close()
    r = res.record
    off = r["base_offset"]
    assert max(abs(off["dx_m"]), abs(off["dy_m"])) > 0.03  # a real positioning error
    assert r["task"] == "box" and r["success"], r
    assert r["end_error_mm"] < 15.0, r


@pytest.mark.parametrize(
    ("symmetry", "turn_deg", "want_mm"),
    [(0, 180.0, 0.0), (0, 63.0, 0.0), (1, 180.0, 74.0), (2, 180.0, 0.0), (2, 90.0, 52.3)],
)
def test_the_grasp_a_symmetric_object_allows_is_judged_as_the_stored_one(
    symmetry, turn_deg, want_mm
):
    """The mug's rim grasp (3.7 cm off the axis) executed on the rim turned by turn_deg: any
    turn is the same grasp for symmetry 0, only half turns for 2, none for 1."""
    from vitvs_cli.sim.grasp.outcome import tcp_error
    from vitvs_cli.sim.grasp.scene import top_down_grasp
    from vitvs_cli.sim.grasp.trial import equivalent_grasps

    T_obj = planar_pose(0.5, 0.1, 30.0, 0.0)
    T_obj_grasp = top_down_grasp((0.037, 0.0, 0.075), 0.0)
    T_tcp = T_obj @ planar_pose(0.0, 0.0, turn_deg) @ T_obj_grasp
    err, tilt = min(
        tcp_error(T_tcp, c) for c in equivalent_grasps(T_obj, T_obj_grasp, symmetry, T_tcp)
    )
    assert err * 1000 == pytest.approx(want_mm, abs=0.1)  # chord 2 r sin(turn / 2)
    assert tilt == pytest.approx(0.0, abs=1e-5)


# Reproducibility ------------------------------------------------------------------------------
_TIMING_KEYS = ("wall_time_s", "time_per_iteration_ms", "seconds")


def _clean(obj):
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items() if k not in _TIMING_KEYS}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    return obj


def _short_recipe():
    """_close_start with 12 servo steps: the servo stops at the cap (a failed trial, so
    --record failed replays it), the grasp is still executed."""
    return _close_start(default_scene("grasp")).with_overrides("control", max_iterations=12)


@pytest.fixture(scope="module")
def repro(tmp_path_factory):
    """The mug's first trial alone, beside car_red (one process, --record failed: both are
    replayed with a recorder), with 2 workers, and after a resume that adds the mug to a
    directory holding car_red. {name: (BatchResult, run directory)}."""
    from vitvs_cli.sim.grasp.run import run_trials

    recipe = _short_recipe()
    cfg = GraspConfig.for_scene(recipe, backbone="dense-sift", renderer="tiny")
    root = tmp_path_factory.mktemp("repro")

    def run(name, instances, **kw):
        sc = recipe.with_trials(1).select(instances=instances)
        out = root / name
        kw = {"record": "none", "progress": False, "recipe": recipe, **kw}
        return run_trials(out, sc, cfg, **kw), out

    res = {"alone": run("alone", ["mug"])}
    res["beside"] = run("beside", ["car_red", "mug"], record="failed")
    res["workers"] = run("workers", ["car_red", "mug"], workers=2)
    res["first"] = run("resume", ["car_red"])
    res["resume"] = run("resume", ["car_red", "mug"])
    return res


def test_refine_stage_time_is_kept_per_iteration(repro):
    """The default (--refine local): the controller's refine stage is a stage of the trial's
    timings (it is not in "matching"); the paper's method (--refine none) has no such stage."""
    recipe = _short_recipe()
    cfg = GraspConfig.for_scene(recipe, backbone="dense-sift", renderer="tiny", refine="none")
    scene = recipe.with_trials(1).select(instances=["mug"])
    session = Session(scene, cfg)
    try:
        coarse = run_trial(session, TrialSpec(0, "mug", "mug", 0)).record
    finally:
        session.world.close()
    r = _mug(repro["alone"][0])
    assert r["refine"] is not None, r  # the default refines
    ms = r["time_per_iteration_ms"]
    assert ms["refine"] > 0.0 and r["refine"]["steps"].get("refined", 0) > 0, r["refine"]
    c = coarse["time_per_iteration_ms"]
    assert "refine" not in c and set(c) == set(ms) - {"refine"} and coarse["refine"] is None


def _mug(batch) -> dict:
    (r,) = [r for r in batch.records if r["instance"] == "mug"]
    return r


def test_a_trial_is_the_same_alone_beside_others_with_workers_and_resumed(repro):
    from vitvs_cli.sim.grasp.trial import trial_id

    want = _clean(_mug(repro["alone"][0]))
    assert want["trial"] == trial_id("mug", 0) and want["iterations"] == 12
    assert want["grasp"]["outcome"]["converged"] is False
    for name in ("beside", "workers", "resume"):
        assert _clean(_mug(repro[name][0])) == want, name
    # final joints and object poses too, not only the logged scalars
    tid = want["trial"]
    a = np.load(repro["alone"][1] / "traj" / f"trial_{tid:04d}.npz")
    for name in ("beside", "workers", "resume"):
        b = np.load(repro[name][1] / "traj" / f"trial_{tid:04d}.npz")
        for k in ("joints", "camera_poses", "T_world_obj_start", "T_world_obj_end"):
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{name} {k}")


def test_a_recorded_replay_equals_its_logged_trial(repro):
    batch, out = repro["beside"]
    assert [r["success"] for r in batch.records] == [False, False]  # 12 steps: not converged
    for r in batch.records:
        assert r.get("recording_note") is None, r
        assert (out / "rrd" / f"trial_{r['trial']:04d}.rrd").exists()


def test_a_directory_extends_with_more_instances(repro):
    first, _ = repro["first"]
    batch, out = repro["resume"]
    assert len(first.records) == 1 and first.records[0]["instance"] == "car_red"
    assert batch.skipped == 1 and len(batch.records) == 2
    (car,) = [r for r in batch.records if r["instance"] == "car_red"]
    assert car == first.records[0]  # read back, not rerun (its timings are the same too)
    lines = (out / "trials.jsonl").read_text().splitlines()
    assert len(lines) == 2  # one new line, not a second car trial
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["trials"]["n"] == 2


def test_trial_ids_do_not_move_when_trials_or_instances_are_added():
    from vitvs_cli.sim.grasp.trial import trial_plan

    sc = default_scene("grasp")
    small = {(s.instance, s.index): s.trial for s in trial_plan(sc.with_trials(1).select(
        instances=["mug"]))}  # fmt: skip
    big = {(s.instance, s.index): s.trial for s in trial_plan(sc.with_trials(3))}
    assert small.items() <= big.items() and len(set(big.values())) == len(big)
    assert big[("mug", 2)] == big[("mug", 0)] + 2


def test_report_with_paper_shows_table2_beside_grasp_runs(repro, tmp_path, capsys):
    from vitvs_cli.cli import main
    from vitvs_cli.report import PAPER_TABLE2

    _, run_dir = repro["resume"]
    out = tmp_path / "report"
    with pytest.raises(SystemExit) as e:
        main(["report", str(run_dir), "--with-paper", "-o", str(out)])
    assert e.value.code == 0, capsys.readouterr().err
    index = (out / "index.md").read_text()
    table2 = index[index.index("## Table II") :]
    assert "car_red" in table2 and "mug" in table2  # the measured rows
    for _task, cat, k, n in PAPER_TABLE2:  # and every quoted row of the paper
        assert f"| {cat} | {k}/{n} ({100 * k / n:.0f}%) |" in table2, cat


def test_grasp_sim_cli_logs_and_resumes(tmp_path, capsys):
    from vitvs_cli.cli import main

    scene = tmp_path / "close.toml"
    text = SCENE_FILES["grasp"].read_text()
    for a, b in (  # the CI-sized trial of _close_start, as a scene file
        ("x_m = [0.46, 0.54]", "x_m = [0.49, 0.51]"),
        ("y_m = [-0.08, 0.08]", "y_m = [-0.02, 0.02]"),
        ("yaw_deg = [-180.0, 180.0]", "yaw_deg = [-8.0, 8.0]"),
        ("camera_xyz_m = [0.5, 0.0, 0.34]", "camera_xyz_m = [0.53, 0.03, 0.36]"),
        ("camera_yaw_deg = 0.0    # joint 7", "camera_yaw_deg = 6.0    # joint 7"),
        ("max_iterations = 400 ", "max_iterations = 150 "),
    ):
        assert a in text, a
        text = text.replace(a, b)
    scene.write_text(text)
    out = tmp_path / "run"
    argv = [
        "grasp-sim", "--scene", str(scene), "--backbone", "dense-sift", "--instances", "car_red",
        "--trials", "1", "--renderer", "tiny", "--record", "all", "--no-progress", "-o", str(out),
    ]  # fmt: skip
    with pytest.raises(SystemExit) as e:
        main(argv)
    o = capsys.readouterr()
    assert e.value.code == 0, o.err
    assert "TinyRenderer" in o.out and "dense-sift" in o.out
    recs = [json.loads(x) for x in (out / "trials.jsonl").read_text().splitlines()]
    assert len(recs) == 1
    r = recs[0]
    for k in ("trial", "task", "category", "instance", "backbone", "success", "failure_reason"):
        assert k in r
    assert r["task"] == "grasp" and r["backbone"] == "dense-sift" and r["iterations"] > 0
    from vitvs_cli.record import read_entities
    from vitvs_cli.sim.grasp.trial import trial_id

    name = f"trial_{trial_id('car_red', 0):04d}"
    ents = read_entities(out / "rrd" / f"{name}.rrd")
    for e in (
        "/world/camera/image",
        "/world/robot",
        "/world/object",
        "/world/camera/pair/lines",
        "/curves/twist/vx",
        "/trial/summary",
    ):
        assert e in ents, e
    assert (out / "traj" / f"{name}.npz").exists()
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["controller"]["renderer"] == "tiny"
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 0
    assert "skipped 1 trial(s)" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        main([*argv[:-2], "--mask", "none", "-o", str(out)])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "another grasp_sim configuration" in err
    assert 'grasp_sim.mask: "depth" here, "none" asked' in err  # names the setting
    with pytest.raises(SystemExit) as e:  # --record-every is not compared on resume
        main([*argv, "--record-every", "3"])
    assert e.value.code == 0 and "skipped 1 trial(s)" in capsys.readouterr().out


def test_grasp_sim_cli_rejects_bad_options(capsys):
    from vitvs_cli.cli import main

    for argv, msg in (
        (["grasp-sim", "--task", "juggle"], "--task must be grasp or box"),
        (["grasp-sim", "--mask", "sam", "--backbone", "dense-sift"], "--mask must be"),
        (["grasp-sim", "--resolution", "big"], "--resolution must look like"),
        (["grasp-sim", "--instances", "teapot"], "unknown instances teapot"),
    ):
        with pytest.raises(SystemExit) as e:
            main(argv)
        err = capsys.readouterr().err
        assert e.value.code == 2 and msg in err and err.count("\n") == 1, err


def test_planar_pose_and_looking_down_frames():
    T = looking_down((0.0, 0.0, 1.0), 0.0)
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1])  # optical axis down
    np.testing.assert_allclose(T[:3, 1], [-1, 0, 0])  # image down = world -x (toward the robot)
    P = planar_pose(0.1, 0.2, 90.0)
    np.testing.assert_allclose(P[:3, 0], [0, 1, 0], atol=1e-12)


def test_scene_refine_options_apply_only_with_a_refine_mode():
    scene = default_scene("grasp")
    assert scene.refine == {"local_method": "lk", "fine_ransac_px": 0.0}
    assert "refine" not in scene.to_dict()  # recorded as the controller's, where they apply
    paper = GraspConfig.for_scene(scene, backbone="dense-sift", refine="none")
    assert paper.controller.refine_options == {}
    for local in (
        GraspConfig.for_scene(scene, backbone="dense-sift"),  # the default mode: local
        GraspConfig.for_scene(scene, backbone="dense-sift", refine="local"),
    ):
        rc = local.controller.refine_config
        assert (rc.mode, rc.local_method, rc.fine_ransac_px) == ("local", "lk", 0.0)
    sparse = GraspConfig.for_scene(scene, backbone="orb")  # nothing to refine: no options
    assert sparse.controller.refine == "none" and sparse.controller.refine_options == {}
    mine = GraspConfig.for_scene(
        scene, backbone="dense-sift", refine="local", refine_options={"local_method": "ncc"}
    )
    rc = mine.controller.refine_config
    assert (rc.local_method, rc.fine_ransac_px) == ("ncc", 0.0)  # overridden key by key

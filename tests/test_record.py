"""Recordings read back with rerun's own reader: blueprint, entities, points, time steps.

Servo and grasp recordings are driven here with synthetic data (record.py's classes used the way
the sim loops use them), plus one end-to-end servo-sim run through the CLI.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from vitvs_cli.camera import Intrinsics
from vitvs_cli.matching import Correspondences
from vitvs_cli.record import (
    APP_IDS,
    GraspRecording,
    ServoRecording,
    read_application_id,
    read_blueprint,
    read_entities,
    read_rows,
    record_match,
    record_rotation,
)
from vitvs_cli.rotation import RotationResult

W, H = 160, 120
K = Intrinsics(150.0, 150.0, 79.5, 59.5, W, H)


def _image(seed: int, w: int = W, h: int = H) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def _corr(seed: int, n: int = 12, w: int = W, h: int = H) -> Correspondences:
    rng = np.random.default_rng(seed)
    lim = np.array([w - 1, h - 1], float)
    return Correspondences(rng.random((n, 2)) * lim, rng.random((n, 2)) * lim, rng.random(n), n)


def _pose(x: float) -> np.ndarray:
    """A camera looking down (OpenCV z = world -z) at height 0.6, shifted by x."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [x, 0.0, 0.6]
    return T


def _step(seed: int, ok: bool = True):
    rng = np.random.default_rng(seed)
    return SimpleNamespace(
        correspondences=_corr(seed),
        ok=ok,
        error_norm=float(rng.random()),
        twist=rng.normal(size=6),
        pixel_error_px=100.0 + seed,  # a pixel figure, apart from the normalised error_norm
    )


def _servo_scene():
    corners = np.array([[-0.3, 0.2, 0], [0.3, 0.2, 0], [0.3, -0.2, 0], [-0.3, -0.2, 0]], float)
    return SimpleNamespace(intrinsics=K, poster_corners_world=lambda: corners)


def _grasp_scene():
    table = {"centre_xy_m": [0.5, 0.0], "size_m": [1.0, 1.0, 0.05], "rgba": [0.7, 0.7, 0.7, 1]}
    return SimpleNamespace(intrinsics=K, table=table, support=None)


def make_servo(path, n: int, image_every: int = 5, record_every: int = 1, finish=True) -> dict:
    rec = ServoRecording(
        path, _servo_scene(), _image(1, 64, 48), _image(2), _pose(0.0), image_every, record_every
    )
    poses = [_pose(0.1 * (n - i) / n) for i in range(n)]
    for it, T in enumerate(poses):
        rec.step(it, T, SimpleNamespace(rgb=_image(10 + it)), _step(it, ok=it != 1))
    record = {"method": "orb", "stop_reason": "settled", "converged": True, "iterations": n}
    if finish:
        rec.finish(record, {"pbvs_poses": np.stack(poses)})
    rec.close()
    return record


def make_grasp(path, n: int, image_every: int = 5) -> dict:
    spec = SimpleNamespace(trial=3, category="car", instance="car_red", index=0)
    mask = np.zeros((H, W), bool)
    mask[30:90, 40:120] = True
    rec = GraspRecording(path, _grasp_scene(), _image(2), mask, spec, image_every)
    rec.start(_pose(0.0), _pose(0.01))
    links = np.array([[0, 0, 0], [0.1, 0, 0.3], [0.3, 0, 0.5]], float)
    aabb = (np.array([0.45, -0.05, 0]), np.array([0.55, 0.05, 0.08]))
    for it in range(n):
        frame = SimpleNamespace(rgb=_image(10 + it), T_world_cam=_pose(0.05 * (n - it) / n))
        rec.step(it, frame, mask, _step(it), links, aabb, _pose(0.01))
    record = {"trial": 3, "success": True, "iterations": n, "servo_stop_reason": "settled"}
    rec.finish(record, {"camera_poses": np.stack([_pose(0.01 * i) for i in range(n + 3)])})
    rec.close()
    return record


def make_match(path):
    return record_match(path, _image(1), _image(2, 140, 100), _corr(5, w=140, h=100), "{}")


def make_rotate(path, score="paper", unscored=()):
    angles = [0.0, 90.0, 180.0, -90.0]
    scores = {0.0: 0.5, 90.0: 0.8, 180.0: 0.4, -90.0: 0.45}
    scores |= {a: float("-inf") for a in unscored}
    res = RotationResult(90.0, scores, {a: _corr(int(a) + 200) for a in angles}, score=score)
    return record_rotation(path, _image(1), {a: _image(int(a) + 300) for a in angles}, res)


MAKERS = {
    "match": lambda p: make_match(p),
    "rotate": lambda p: make_rotate(p),
    "servo": lambda p: make_servo(p, 7),
    "grasp": lambda p: make_grasp(p, 7),
}


def _named_entities(bp: dict) -> set[str]:
    """Entity paths a blueprint's views name: origins and included query paths."""
    out = set()
    for v in bp["views"]:
        out.add(v["origin"])
        for q in v["contents"]:
            q = q.strip()
            if q.startswith("-"):
                continue
            out.add(q.lstrip("+ ").strip().replace("$origin", v["origin"]))
    return out


def _exists(path: str, entities: set[str]) -> bool:
    if path.endswith("/**"):
        root = path[:-3]
        return any(e == root or e.startswith(root + "/") for e in entities)
    return path in entities or any(e.startswith(path.rstrip("/") + "/") for e in entities)


def _check_blueprint(path, kind: str) -> set[str]:
    bp = read_blueprint(path)
    assert bp, f"{kind}: no blueprint in the file"
    assert bp["application_id"] == APP_IDS[kind] == read_application_id(path)
    assert len(bp["views"]) >= 3
    ents = read_entities(path)
    missing = [p for p in sorted(_named_entities(bp)) if not _exists(p, ents)]
    assert not missing, f"{kind}: the blueprint names entities that are not there: {missing}"
    return ents


@pytest.mark.parametrize("kind", list(MAKERS))
def test_every_kind_has_a_blueprint_naming_only_entities_that_exist(tmp_path, kind):
    path = tmp_path / f"{kind}.rrd"
    MAKERS[kind](path)
    _check_blueprint(path, kind)


def test_application_ids_differ(tmp_path):
    ids = set()
    for kind, make in MAKERS.items():
        make(tmp_path / f"{kind}.rrd")
        ids.add(read_application_id(tmp_path / f"{kind}.rrd"))
    assert len(ids) == len(MAKERS)


def test_blueprint_check_catches_a_missing_entity(tmp_path):
    # the check above can fail: a view on an entity that was never logged is reported
    path = tmp_path / "m.rrd"
    make_match(path)
    bp = read_blueprint(path)
    bp["views"].append({"origin": "/match/nothing", "contents": ["/match/nothing/**"]})
    assert not _exists("/match/nothing/**", read_entities(path))
    assert "/match/nothing" in _named_entities(bp)


def _image_size(path, entity: str) -> tuple[int, int]:
    """(width, height) of the image stored at entity, decoded from its PNG/JPEG bytes."""
    rows = read_rows(path, entity, "EncodedImage:blob")
    assert rows, entity
    blob = np.asarray(rows[-1][1][0], np.uint8)
    im = cv2.imdecode(blob, cv2.IMREAD_UNCHANGED)
    return im.shape[1], im.shape[0]


def _inside(points, size) -> bool:
    p = np.asarray(points, float).reshape(-1, 2)
    return bool(np.all((p >= 0) & (p <= np.array(size, float))))


def test_match_points_lie_inside_their_images_and_are_labelled(tmp_path):
    path = make_match(tmp_path / "m.rrd")
    for side in ("desired", "current"):
        size = _image_size(path, f"/match/{side}/image")
        (_, pts), *_ = read_rows(path, f"/match/{side}/points", "Points2D:positions")
        assert len(pts) == 12 and _inside(pts, size), side
        (_, labels), *_ = read_rows(path, f"/match/{side}/points", "Points2D:labels")
        assert labels == [str(i) for i in range(12)]
        (_, radii), *_ = read_rows(path, f"/match/{side}/points", "Points2D:radii")
        assert min(abs(r) for r in radii) > 3.0  # negative: UI points, drawn at any zoom
    assert _image_size(path, "/match/desired/image") == (W, H)
    assert _image_size(path, "/match/current/image") == (140, 100)
    # the pair lines run from the desired image to the current one, shifted by its offset
    (_, dx), *_ = read_rows(path, "/match/current", "Transform3D:translation")
    (_, strips), *_ = read_rows(path, "/match/pair/lines", "LineStrips2D:strips")
    (dx, _, _) = dx[0]
    assert dx >= W
    c = np.array([s[1] for s in strips]) - (dx, 0.0)
    (_, cur), *_ = read_rows(path, "/match/current/points", "Points2D:positions")
    np.testing.assert_allclose(c, cur, atol=1e-4)


def test_rotate_stores_the_desired_image_once_and_charts_scores(tmp_path):
    path = make_rotate(tmp_path / "r.rrd")
    ents = read_entities(path)
    images = [e for e in ents if e.endswith("image")]
    tags = ("0", "90", "180", "m90")
    want = ["/rotation/desired/image"] + [f"/rotation/angle_{t}/current/image" for t in tags]
    assert sorted(images) == sorted(want)
    bp = read_blueprint(path)
    names = [v.get("name", "") for v in bp["views"]]
    assert sum("deg" in n and "rotated" in n for n in names) == 4
    assert any("(chosen)" in n and n.startswith("90 deg") for n in names)
    vals = read_rows(path, "/rotation/chart/scores", "BarChart:values")[0][1][0]["buffer"]
    chosen = read_rows(path, "/rotation/chart/chosen", "BarChart:values")[0][1][0]["buffer"]
    assert np.count_nonzero(chosen) == 1 and max(chosen) == pytest.approx(0.8)
    for a in ("0", "90", "180", "m90"):
        (_, pts), *_ = read_rows(path, f"/rotation/angle_{a}/current/points", "Points2D:positions")
        assert _inside(pts, (W, H))
    assert len(vals) == 4
    assert "mean similarity by angle (green: chosen 90 deg)" in names


def test_rotate_recording_names_the_score_it_charts(tmp_path):
    """The chart and the score list say what was scored (geometric is rotate's default)."""
    path = make_rotate(tmp_path / "g.rrd", score="geometric", unscored=(180.0,))
    names = [v.get("name", "") for v in read_blueprint(path)["views"]]
    assert "consistent-pair share by angle (green: chosen 90 deg)" in names
    assert not any("mean similarity" in n for n in names)
    (_, text), *_ = read_rows(path, "/rotation/scores", "TextDocument:text")
    doc = str(text)
    assert "score geometric" in doc and "90 deg: consistent-pair share 0.8000" in doc
    assert "mean similarity" not in doc and "inf" not in doc  # no made-up number
    assert "180 deg: not scored (" in doc
    # the viewer draws each bar from its abscissa on: abscissae are shifted by half a width so
    # that each bar is centred on its angle (-90, 0, 90, 180; width 0.8 x 90)
    (_, x), *_ = read_rows(path, "/rotation/chart/scores", "BarChart:abscissa")
    (_, w), *_ = read_rows(path, "/rotation/chart/scores", "BarChart:widths")
    centres = np.asarray(x[0]["buffer"], float) + np.asarray(w, float).ravel() / 2
    np.testing.assert_allclose(centres, [-90.0, 0.0, 90.0, 180.0])


@pytest.mark.parametrize("kind", ["servo", "grasp"])
@pytest.mark.parametrize("n", [7, 10])
def test_loop_one_step_per_iteration_and_the_last_always_logged(tmp_path, kind, n):
    path = tmp_path / f"{kind}.rrd"
    (make_servo if kind == "servo" else make_grasp)(path, n)
    ents = _check_blueprint(path, kind)
    for e in ["/curves/twist/" + c for c in ("vx", "vy", "vz", "wx", "wy", "wz")] + [
        "/curves/translation_error_m",
        "/curves/rotation_error_deg",
        "/curves/pairs",
    ]:
        steps = [t for t, _ in read_rows(path, e, "Scalars:scalars")]
        assert steps == list(range(n)), e
    # iteration 1 had no usable step: no feature error there
    fe = [t for t, _ in read_rows(path, "/curves/feature_error", "Scalars:scalars")]
    assert fe == [i for i in range(n) if kind == "grasp" or i != 1]
    # the median pair distance in pixels beside it, its own series (not the normalised |e|)
    px = read_rows(path, "/curves/pixel_error_px", "Scalars:scalars")
    assert [t for t, _ in px] == fe
    assert [float(np.ravel(v)[0]) for _, v in px] == [100.0 + t for t in fe]
    # images every 5 iterations and the last one; the trajectory every iteration, complete
    img = [t for t, _ in read_rows(path, "/world/camera/image", "EncodedImage:blob")]
    assert img == sorted({*range(0, n, 5), n - 1})
    traj = read_rows(path, "/world/trajectory", "LineStrips3D:strips")
    assert [t for t, _ in traj] == list(range(n)) and len(traj[-1][1][0]) == n
    poses = [t for t, _ in read_rows(path, "/world/pose", "Transform3D:translation")]
    assert poses == list(range(n))
    assert "/run/summary" in ents


def test_loop_points_lie_inside_the_image(tmp_path):
    path = tmp_path / "s.rrd"
    make_servo(path, 6)
    (_, res), *_ = read_rows(path, "/world/camera", "Pinhole:resolution")
    assert _image_size(path, "/world/camera/image") == (W, H) == tuple(res[0])
    assert _image_size(path, "/world/camera/pair/desired") == (W, H)
    for e in ("points", "desired_points"):
        for _, pts in read_rows(path, f"/world/camera/image/{e}", "Points2D:positions"):
            assert len(pts) == 12 and _inside(pts, (W, H)), e
    # the error arrows go from each current point to its desired point
    (_, o), *_ = read_rows(path, "/world/camera/image/error", "Arrows2D:origins")
    (_, v), *_ = read_rows(path, "/world/camera/image/error", "Arrows2D:vectors")
    (_, d), *_ = read_rows(path, "/world/camera/image/desired_points", "Points2D:positions")
    np.testing.assert_allclose(np.add(o, v), d, atol=1e-4)


def test_record_every_thins_the_pose_but_keeps_the_last(tmp_path):
    path = tmp_path / "s.rrd"
    make_servo(path, 8, image_every=1, record_every=3)
    traj = read_rows(path, "/world/trajectory", "LineStrips3D:strips")
    assert [t for t, _ in traj] == [0, 3, 6, 7] and len(traj[-1][1][0]) == 8
    img = [t for t, _ in read_rows(path, "/world/camera/image", "EncodedImage:blob")]
    assert img == list(range(8))
    twist = [t for t, _ in read_rows(path, "/curves/twist/wz", "Scalars:scalars")]
    assert twist == list(range(8))


def test_servo_summary_and_reference(tmp_path):
    path = tmp_path / "s.rrd"
    rec = make_servo(path, 5)
    ((_, (text,)),) = read_rows(path, "/run/summary", "TextDocument:text")
    for k, v in rec.items():
        assert f"| {k} | {v} |" in text
    (_, strips), *_ = read_rows(path, "/world/reference", "LineStrips3D:strips")
    assert len(strips[0]) == 5
    # without finish() the summary says what the recording itself saw
    make_servo(tmp_path / "t.rrd", 4, finish=False)
    ((_, (text,)),) = read_rows(tmp_path / "t.rrd", "/run/summary", "TextDocument:text")
    assert "| iterations logged | 4 |" in text


def test_grasp_summary_and_masks(tmp_path):
    path = tmp_path / "g.rrd"
    rec = make_grasp(path, 6)
    ((_, (text,)),) = read_rows(path, "/trial/summary", "TextDocument:text")
    assert json.loads(text) == rec
    ents = read_entities(path)
    for e in ("/world/camera/mask", "/world/camera/pair/mask", "/world/robot", "/world/object"):
        assert e in ents, e
    robot = [t for t, _ in read_rows(path, "/world/robot", "LineStrips3D:strips")]
    assert robot == list(range(6))


def test_a_failed_recording_leaves_nothing(tmp_path):
    path = tmp_path / "s.rrd"
    rec = ServoRecording(path, _servo_scene(), _image(1, 64, 48), _image(2), _pose(0.0))
    rec.step(0, _pose(0.1), SimpleNamespace(rgb=_image(3)), _step(0))
    rec.close(keep=False)
    assert not list(tmp_path.iterdir())


def test_cli_servo_sim_orb_recording(tmp_path, capsys):
    from vitvs_cli.cli import main
    from vitvs_cli.runs import read_records

    out = tmp_path / "orb"
    args = ["servo-sim", "--method", "orb", "--poses", "1", "--record", "1", "-o", str(out)]
    args += ["--protocol", "strict", "--max-iterations", "40"]
    with pytest.raises(SystemExit) as e:
        main(args)
    assert e.value.code == 0, capsys.readouterr().err
    (r,) = read_records(out)
    path = out / "rrd" / "run_0000.rrd"
    ents = _check_blueprint(path, "servo")
    n = r["iterations"]
    for c in ("vx", "wz"):
        assert [t for t, _ in read_rows(path, f"/curves/twist/{c}", "Scalars:scalars")] == list(
            range(n)
        )
    traj = read_rows(path, "/world/trajectory", "LineStrips3D:strips")
    assert traj[-1][0] == n - 1 and len(traj[-1][1][0]) == n
    img = [t for t, _ in read_rows(path, "/world/camera/image", "EncodedImage:blob")]
    assert img[-1] == n - 1
    (_, res), *_ = read_rows(path, "/world/camera", "Pinhole:resolution")
    for _, pts in read_rows(path, "/world/camera/image/points", "Points2D:positions"):
        assert _inside(pts, res[0])
    assert "/world/poster" in ents and "/world/desired_camera" in ents


def test_nothing_matched_and_grey_images_are_recorded(tmp_path):
    path = tmp_path / "e.rrd"
    rec = ServoRecording(path, _servo_scene(), _image(1, 64, 48), _image(2)[:, :, 0], _pose(0.0))
    lost = SimpleNamespace(
        correspondences=Correspondences.empty(),
        ok=False,
        error_norm=np.nan,
        twist=np.zeros(6),
        pixel_error_px=np.nan,
    )
    for it in range(3):
        rec.step(it, _pose(0.1), SimpleNamespace(rgb=_image(3)[:, :, 1]), lost)
    rec.close()
    assert read_rows(path, "/world/camera/image/points", "Points2D:positions") == [
        (0, []),
        (2, []),
    ]
    assert read_rows(path, "/curves/feature_error", "Scalars:scalars") == []
    assert read_rows(path, "/curves/pixel_error_px", "Scalars:scalars") == []
    assert [t for t, _ in read_rows(path, "/curves/pairs", "Scalars:scalars")] == [0, 1, 2]
    assert _image_size(path, "/world/camera/pair/desired") == (W, H)
    # a step with a twist but no pairs (dvs): its error logged, no pair distance (NaN)
    path = tmp_path / "dvs.rrd"
    rec = ServoRecording(path, _servo_scene(), _image(1, 64, 48), _image(2)[:, :, 0], _pose(0.0))
    pairless = SimpleNamespace(
        correspondences=Correspondences.empty(),
        ok=True,
        error_norm=3.0,
        twist=np.zeros(6),
        pixel_error_px=np.nan,
    )
    for it in range(2):
        rec.step(it, _pose(0.1), SimpleNamespace(rgb=_image(3)[:, :, 1]), pairless)
    rec.close()
    assert [t for t, _ in read_rows(path, "/curves/feature_error", "Scalars:scalars")] == [0, 1]
    assert read_rows(path, "/curves/pixel_error_px", "Scalars:scalars") == []

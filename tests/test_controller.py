import cv2
import numpy as np
import pytest

from vitvs_cli.controllers import ViTVS, ViTVSConfig
from vitvs_cli.errors import ConfigError, InputFileError, ShapeError
from vitvs_cli.rotation import rotate_image

CFG = ViTVSConfig(backbone="dense-sift", refine="none")  # the paper's coarse pairs


def test_step_returns_twist_and_diagnostics(pair, cam):
    d, c, _ = pair
    vs = ViTVS(d, cam, CFG)
    out = vs.step(c, np.full(c.shape[:2], 0.6, np.float32))
    assert out.ok and out.twist.shape == (6,)
    assert len(out.correspondences) == 24
    assert out.error_norm > 0
    assert {"preprocess", "backbone", "binning", "matching", "control"} <= set(out.timings)
    # the same image gives zero error and a zero raw twist; the filtered one keeps (1 - alpha)
    # of the last step's (the EMA's memory)
    still = vs.step(d, np.full(d.shape[:2], 0.6, np.float32))
    assert still.error_norm == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(still.ibvs.raw_twist, 0.0, atol=1e-12)
    np.testing.assert_allclose(still.twist, (1.0 - CFG.alpha) * out.twist, atol=1e-12)


def test_reset_reproduces_a_run(pair, cam):
    d, c, _ = pair
    depth = np.full(c.shape[:2], 0.6, np.float32)
    vs = ViTVS(d, cam, CFG)
    steps = [vs.step(c, depth) for _ in range(3)]
    a = [s.twist for s in steps]
    vs.reset()
    b = [vs.step(c, depth).twist for _ in range(3)]
    np.testing.assert_allclose(a, b)
    # the filter carries state between steps: v_k = alpha raw_k + (1 - alpha) v_{k-1}
    for prev, now in zip(steps[:-1], steps[1:], strict=True):
        want = CFG.alpha * now.ibvs.raw_twist + (1.0 - CFG.alpha) * prev.twist
        np.testing.assert_allclose(now.twist, want, atol=1e-12)
        assert not np.allclose(now.twist, now.ibvs.raw_twist)


def test_rotation_compensation_through_controller(pair, cam):
    d, _, _ = pair
    vs = ViTVS(d, cam, CFG)
    assert vs.compensate_rotation(rotate_image(d, 180)).angle_deg == 180.0


@pytest.mark.parametrize("method", ["orb", "sift", "akaze"])
def test_sparse_methods_share_the_controller(pair, cam, method):
    d, c, _ = pair
    vs = ViTVS(d, cam, ViTVSConfig(backbone=method))
    out = vs.step(c, np.full(c.shape[:2], 0.6, np.float32))
    assert out.ok and len(out.correspondences) == 24


def test_sparse_methods_take_grey_images_and_a_depth_function(pair, cam):
    d, c, _ = pair
    grey = [cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in (d, c)]
    depth = np.full(c.shape[:2], 0.6, np.float32)
    a = ViTVS(d, cam, ViTVSConfig(backbone="orb")).step(c, depth)
    vs = ViTVS(grey[0], cam, ViTVSConfig(backbone="orb"))
    b = vs.step(grey[1], lambda px: depth[0, : len(px)])
    # the detector converts colour to the same grey: the same pairs and twist
    np.testing.assert_array_equal(a.correspondences.current_px, b.correspondences.current_px)
    np.testing.assert_allclose(a.twist, b.twist)
    with pytest.raises(ShapeError, match="RGB array"):  # DINOv2 / dense-sift need colour
        ViTVS(grey[0], cam, CFG)
    with pytest.raises(ShapeError, match="depth function returned"):
        ViTVS(d, cam, ViTVSConfig(backbone="orb")).step(c, lambda px: np.ones(3))


def test_lost_target_is_a_typed_result(pair, cam):
    d, c, _ = pair
    vs = ViTVS(d, cam, CFG)
    out = vs.step(c, np.full(c.shape[:2], 0.6), mask=np.zeros(c.shape[:2], bool))
    assert not out.ok and out.status == "not_enough_features"
    np.testing.assert_array_equal(out.twist, 0)


def test_bad_inputs(pair, cam):
    d, c, _ = pair
    with pytest.raises(ShapeError, match="desired mask is empty"):
        ViTVS(d, cam, CFG, desired_mask=np.zeros(d.shape[:2], bool))
    with pytest.raises(ShapeError, match="intrinsics say 640x480"):
        ViTVS(d[:100], cam, CFG)
    vs = ViTVS(d, cam, CFG)
    with pytest.raises(ShapeError, match="depth"):
        vs.step(c, np.ones((10, 10)))
    with pytest.raises(ConfigError, match="controller: unknown option"):
        ViTVSConfig.from_dict({"backbone": "dense-sift", "lambda": 1})
    with pytest.raises(ConfigError, match="unknown backbone 'resnet'"):
        ViTVSConfig(backbone="resnet")


def test_every_controller_steps_an_observation_with_the_same_timing_keys(pair, cam):
    from vitvs_cli.controllers import (
        TIMING_KEYS,
        Controller,
        Observation,
        PbvsController,
        PhotometricVS,
    )
    from vitvs_cli.geometry import make_T

    d, c, _ = pair
    depth = np.full(c.shape[:2], 0.6, np.float32)
    T = make_T(np.eye(3), np.array([0.01, 0.0, 0.0]))
    obs = Observation(c, depth, None, T)
    ctrls = [
        ViTVS(d, cam, CFG),
        ViTVS(d, cam, CFG.replace(backbone="orb")),
        PhotometricVS(d, depth, cam),
        PbvsController(np.eye(4), 0.5, 1.0, 1.0),
    ]
    for ctrl in ctrls:
        assert isinstance(ctrl, Controller)
        ctrl.reset(seed=3)
        a = ctrl.step(obs)
        assert a.twist.shape == (6,) and a.ok
        assert set(TIMING_KEYS) <= set(a.timings)
        assert isinstance(ctrl.describe_config(), dict)
    # the positional form of the same step gives the same twist
    vs = ctrls[0]
    vs.reset(seed=3)
    a = vs.step(obs).twist
    vs.reset(seed=3)
    np.testing.assert_array_equal(a, vs.step(c, depth).twist)
    with pytest.raises(ConfigError, match="not both"):
        vs.step(obs, depth)
    # PBVS from the true pose only: 1 cm along +x -> straight back, gain 0.5, alpha 1
    np.testing.assert_allclose(ctrls[3].step(obs).twist, [-0.005, 0, 0, 0, 0, 0], atol=1e-15)


# ---- rotation scores through the controller (issue 16) --------------------------------------
from vitvs_cli.features import DenseExtractor  # noqa: E402
from vitvs_cli.rotation import (  # noqa: E402
    SCORES,
    DenseCandidates,
    RotationConfig,
    SparseCandidates,
    compensate_rotation,
)


@pytest.mark.parametrize("backbone", ["dense-sift", "orb"])
@pytest.mark.parametrize("score", SCORES)
def test_compensate_rotation_uses_the_configured_score(pair, cam, backbone, score):
    d, _, _ = pair
    cfg = ViTVSConfig(backbone=backbone, rotation_score=score, rotation_margin=0.05)
    vs = ViTVS(d, cam, cfg)
    current = rotate_image(d, -90.0)
    res = vs.compensate_rotation(current)
    assert res.score == score and set(res.candidates) >= {0.0, 90.0, 180.0, -90.0}
    # the same decision as the library's one loop with that score, for dense and sparse
    if backbone == "orb":
        matcher = SparseCandidates(vs._sparse, vs._desired)
    else:
        matcher = DenseCandidates(vs.extractor, vs._desired)
    rc = RotationConfig(score, margin=0.05)
    want = compensate_rotation(matcher, current, config=rc)
    assert res.scores == want.scores and res.angle_deg == want.angle_deg
    if backbone == "dense-sift":  # rotation-variant features: every score finds the turn
        assert res.decided and res.angle_deg == 90.0
    elif score == "geometric":  # ORB is rotation invariant: only geometry tells the turn
        assert res.decided and res.angle_deg == 90.0


def test_the_paper_score_is_the_authors(pair, cam):
    """--rotation-score paper as the authors' benchmark scores (K = 48 pairs drawn with the
    controller's seed, quarter turns within the image size): the library's dense form, with
    which the golden records of the paper's method were made."""
    d, _, _ = pair
    cfg = CFG.replace(rotation_score="paper", seed=7)  # seeds 0 and 7 draw different pairs
    vs = ViTVS(d, cam, cfg)
    rc = cfg.rotation
    assert (rc.score, rc.scoring_pairs, rc.keep_quarter_turn_size) == ("paper", 48, True)
    current = rotate_image(d, 90.0)
    res = vs.compensate_rotation(current)
    assert res.score == "paper" and res.angle_deg == -90.0
    ex = DenseExtractor(vs.extractor.backbone, cfg.beta)
    legacy = compensate_rotation(ex, ex.describe([d]), current, seed=7)
    assert res.scores == legacy.scores
    assert compensate_rotation(ex, ex.describe([d]), current).scores != res.scores  # seed 0
    # K = 0 falls back to the controller's num_pairs
    assert cfg.replace(rotation_pairs=0).rotation.scoring_pairs == cfg.num_pairs


def test_default_rotation_score_is_geometric_but_in_grasp_sim(pair, cam):
    """Unless told, the controller and servo-sim's ViT-VS runs score with geometric, grasp-sim
    with paper; a run that does not compensate records paper (unused, as every stored row of
    the baselines does), and a row label names a score other than the paper's."""
    from vitvs_cli.config import GraspConfig, ServoConfig

    d, _, _ = pair
    assert CFG.rotation_score is None and CFG.rotation.score == "geometric"
    assert CFG.resolved().rotation_score == "geometric"
    res = ViTVS(d, cam, CFG).compensate_rotation(rotate_image(d, 90.0))
    assert res.score == "geometric" and res.angle_deg == -90.0
    s = ServoConfig(backbone="dense-sift")
    assert s.controller.rotation_score == "geometric" and "rotation geometric" in s.label
    paper = ServoConfig(backbone="dense-sift", rotation_score="paper")
    assert paper.controller.rotation_score == "paper" and "rotation" not in paper.label
    for other in (ServoConfig(method="orb"), ServoConfig(rotation_compensation=False)):
        assert other.controller.rotation_score == "paper", other.label
    assert ServoConfig(method="orb", rotation_score="geometric").controller.rotation_score == (
        "geometric"
    )
    assert GraspConfig(controller=CFG).controller.rotation_score == "paper"
    told = GraspConfig(controller=CFG.replace(rotation_score="geometric"))
    assert told.controller.rotation_score == "geometric"


def test_featureless_view_is_no_decision(cam, pair):
    d, _, _ = pair
    for backbone in ("dense-sift", "orb"):
        res = ViTVS(d, cam, ViTVSConfig(backbone=backbone)).compensate_rotation(np.zeros_like(d))
        assert not res.decided and res.angle_deg == 0.0 and "no decision" in res.status


def test_pixel_error_is_the_median_pair_distance_and_zero_at_the_goal(cam, pair):
    d, c, _ = pair
    depth = np.full(c.shape[:2], 0.6, np.float32)
    out = ViTVS(d, cam, CFG).step(c, depth)
    pc = out.correspondences
    want = np.median(np.hypot(*(pc.current_px - pc.desired_px).T))
    assert out.pixel_error_px == pytest.approx(want) and out.pixel_error_px > 1.0
    assert ViTVS(d, cam, CFG).step(d, depth).pixel_error_px == 0.0


def test_a_desired_view_without_features_is_refused(cam, pair):
    from vitvs_cli.errors import NotEnoughFeaturesError

    d, c, _ = pair
    flat = np.full_like(d, 128)
    for backbone, found in (("dense-sift", "0 of its 22x22 patches"), ("orb", "0 orb keypoints")):
        with pytest.raises(NotEnoughFeaturesError, match=found):
            ViTVS(flat, cam, ViTVSConfig(backbone=backbone))
        # matching alone may take it (no pairs is then the answer)
        vs = ViTVS(flat, cam, ViTVSConfig(backbone=backbone), require_features=False)
        assert len(vs.match(c)) == 0
    # a mask leaving only two textured patches is refused too; three are enough
    (h, w), g = d.shape[:2], 22  # the 22 x 22 patch grid of the 308 px input
    for patches, refused in ((2, True), (3, False)):
        mask = np.zeros((h, w), bool)
        mask[h // 2 : h // 2 + h // g, w // 2 : w // 2 + patches * w // g + 2] = True
        if refused:
            with pytest.raises(NotEnoughFeaturesError, match="2 of its .* inside the desired"):
                ViTVS(d, cam, CFG, desired_mask=mask)
        else:
            ViTVS(d, cam, CFG, desired_mask=mask)


# ---- refinement stage (issue 11) ------------------------------------------------------------
def test_refined_step_reports_status_coarse_pairs_and_stage_times(pair, cam):
    d, c, H = pair
    depth = np.full(c.shape[:2], 0.6, np.float32)
    coarse = ViTVS(d, cam, CFG).step(c, depth)
    assert coarse.refine_status == "off" and coarse.coarse is coarse.correspondences
    assert not any(k.startswith("refine") for k in coarse.timings)
    default = ViTVSConfig(backbone="dense-sift")  # refines with local unless told
    assert default.refine is None and default.refine_mode == "local"
    out = ViTVS(d, cam, default).step(c, depth)
    assert out.ok and out.refine_status == "refined"
    # the same coarse draw (same seed), then refined: much closer to the true positions
    np.testing.assert_array_equal(out.coarse.current_px, coarse.correspondences.current_px)
    from vitvs_cli.textures import project_homography

    def err(corr):
        return np.median(
            np.linalg.norm(project_homography(H, corr.desired_px) - corr.current_px, axis=1)
        )

    assert err(out.correspondences) < 0.25 * err(out.coarse)
    t = out.timings
    assert {"features", "matching", "control", "refine", "refine_track"} <= set(t)
    assert t["refine_track"] <= t["refine"] and t["matching"] >= 0


def test_refine_waits_until_the_coarse_error_is_small(pair, cam):
    d, c, _ = pair
    cfg = CFG.replace(refine="local", refine_options={"engage_below": 0.01})
    out = ViTVS(d, cam, cfg).step(c, np.full(c.shape[:2], 0.6, np.float32))
    assert out.refine_status == "waiting" and out.coarse is out.correspondences


@pytest.mark.parametrize(
    "options,match",
    [
        ({"refine": "fancy"}, "refine: unknown mode 'fancy'"),
        ({"refine": "local", "refine_options": {"colour": 1}}, "refine: unknown option"),
        ({"refine": "local", "refine_options": {"min_pairs": 1}}, "min_pairs must be"),
        ({"refine_options": {"mode": "local"}}, "give the mode as refine"),
        ({"refine_options": "local"}, "refine_options must be a mapping"),
        ({"refine": "local", "backbone": "orb"}, "needs a dense backbone"),
        ({"rotation_score": "votes"}, "unknown rotation score 'votes'"),
        ({"rotation_margin": 1.5}, "rotation margin must be in"),
        ({"rotation_pairs": -1}, "rotation_pairs must be"),
        ({"rotation_keep_size": "yes"}, "rotation_keep_size must be"),
    ],
)
def test_bad_refine_and_rotation_options(options, match):
    with pytest.raises(ConfigError, match=match):
        ViTVSConfig(**{"backbone": "dense-sift", **options})


def test_new_options_round_trip_through_servo_config():
    from vitvs_cli.config import ServoConfig

    s = ServoConfig(backbone="dense-sift", refine="subpatch", rotation_score="buddies")
    assert s.controller.refine_config.mode == "subpatch"
    assert s.controller.rotation.score == "buddies"
    again = ServoConfig.from_dict(s.to_dict())
    assert again == s
    with pytest.raises(ConfigError, match="needs a dense backbone"):
        ServoConfig(method="sift", refine="local")


def test_depth_that_is_not_metres_is_refused_or_warned(pair, cam):
    """A robot loop's depth goes through check_depth: a RealSense uint16 image (millimetres)
    is refused, not servoed on as metres; float millimetres warn; no depth at the pairs is
    its own status, not "not_enough_features"."""
    from vitvs_cli.errors import VitvsWarning

    d, c, _ = pair
    vs = ViTVS(d, cam, CFG)
    shape = c.shape[:2]
    with pytest.raises(ShapeError, match="integer array .uint16. is not metres"):
        vs.step(c, np.full(shape, 600, np.uint16))
    with pytest.raises(ShapeError, match="negative depth"):
        vs.step(c, np.full(shape, -0.6))
    with pytest.raises(ShapeError, match="dtype complex"):
        vs.step(c, np.full(shape, 0.6 + 0.1j))
    with pytest.warns(VitvsWarning, match="millimetres given as metres"):
        out = vs.step(c, np.full(shape, 600.0))
    assert out.ok  # a warning: a far scene is not impossible
    for unknown in (np.zeros(shape), np.full(shape, np.nan)):
        out = vs.step(c, unknown)
        assert not out.ok and out.status == "unknown_depth" and len(out.correspondences) == 24
    masked = np.ma.masked_array(np.full(shape, 0.6), mask=np.ones(shape, bool))
    assert vs.step(c, masked).status == "unknown_depth"  # masked pixels are unknown
    with pytest.raises(ShapeError, match="not numbers"):
        ViTVS(d, cam, ViTVSConfig(backbone="orb")).step(c, lambda px: ["a"] * len(px))


def test_wrong_argument_types_are_named(pair, cam, tmp_path):
    from vitvs_cli.camera import Intrinsics

    d, _, _ = pair
    with pytest.raises(ConfigError, match="intrinsics must be a vitvs_cli.camera.Intrinsics"):
        ViTVS(d, cam.K, CFG)
    with pytest.raises(ConfigError, match="config must be a ViTVSConfig"):
        ViTVS(d, cam, "dense-sift")
    with pytest.raises(ConfigError, match="backbone must be a built Backbone"):
        ViTVS(d, cam, CFG, backbone="dense-sift")
    with pytest.raises(ShapeError, match="bool or numeric"):
        ViTVS(d, cam, CFG, desired_mask=np.full(d.shape[:2], "1"))
    small = np.zeros(d.shape[:2], bool)
    small[100:105, 100:105] = True  # 5 x 5 px: inside one patch, covering none of the grid
    with pytest.raises(ShapeError, match="covers no patch"):
        ViTVS(d, cam, CFG, desired_mask=small)
    vs = ViTVS(d, cam, CFG)
    for seed in (-1, 1.5, True):
        with pytest.raises(ConfigError, match="seed must be"):
            vs.reset(seed)
    good = dict(fx=250.0, fy=250.0, cx=160.0, cy=120.0, width=320, height=240)
    for bad, needle in (
        ({"fx": "250"}, "fx must be a number"),
        ({"fy": None}, "fy must be a number"),
        ({"width": "320"}, "width must be a whole number"),
        ({"height": 240.0}, "height must be a whole number"),
        ({"fx": 1e-160}, "must be in"),
        ({"fy": 1e308}, "must be in"),
    ):
        with pytest.raises(ConfigError, match=needle):
            Intrinsics(**{**good, **bad})
    assert Intrinsics(**{**good, "fx": np.float32(250), "width": np.int64(320)}).width == 320
    # a principal point outside the image (intrinsics of another resolution?) is noted; an
    # intrinsics file with one warns, naming the file
    import json
    import warnings

    from vitvs_cli.errors import VitvsWarning

    assert Intrinsics(**good).principal_point_note() is None
    assert "outside the 320x240 image" in Intrinsics(**{**good, "cx": 640.0}).principal_point_note()
    f = tmp_path / "k.json"
    f.write_text(json.dumps({**good, "cy": -3.0}))
    with pytest.warns(VitvsWarning, match=f"{f}: the principal point \\(160, -3\\) lies outside"):
        Intrinsics.from_json(f)
    for w in ("1e400", "NaN"):  # JSON's inf and NaN: a one-line error, not int()'s traceback
        f.write_text(json.dumps(good).replace("320", w))
        with pytest.raises(InputFileError, match="width must be a whole number of pixels, got"):
            Intrinsics.from_json(f)
    f.write_text(json.dumps({**good, "fx": 10**400}))  # an int past float's range
    with pytest.raises(InputFileError, match="int too large to convert to float"):
        Intrinsics.from_json(f)
    f.write_text(json.dumps(good))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Intrinsics.from_json(f)
    # from a 3x3 camera matrix, as calibrateCamera gives it; skew refused
    K = Intrinsics(**good).K
    assert Intrinsics.from_matrix(K, 320, 240) == Intrinsics(**good)
    for bad in (K[:2], K + np.array([[0, 1.0, 0], [0, 0, 0], [0, 0, 0]])):
        with pytest.raises(ConfigError, match="camera matrix"):
            Intrinsics.from_matrix(bad, 320, 240)
    # the matrix given to the constructor itself: pointed to from_matrix (not a TypeError)
    for call in (lambda: Intrinsics(K), lambda: Intrinsics(K, 320, 240), lambda: Intrinsics(fx=K)):
        with pytest.raises(ConfigError, match=r"use Intrinsics.from_matrix\(K, width, height\)"):
            call()
    import copy
    import inspect
    import pickle

    k = Intrinsics(**good)  # copies and pickles (multiprocessing) still build it
    assert pickle.loads(pickle.dumps(k)) == k == copy.deepcopy(k)
    assert list(inspect.signature(Intrinsics).parameters) == list(good)  # help() names them


def test_the_readme_robot_loop_runs_as_written_and_converges():
    """The README's "In your own robot loop" code, run as it stands (dense-sift for the DINOv2
    default, which has no weights here) against the poster renderer as camera and robot."""
    import re
    from pathlib import Path

    from vitvs_cli.geometry import apply_camera_twist, make_T, pose_error
    from vitvs_cli.sim.poster import PosterRenderer
    from vitvs_cli.sim.scene import SceneConfig

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("## In your own robot loop", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert "ViTVSConfig()" in code
    code = code.replace("ViTVSConfig()", 'ViTVSConfig(backbone="dense-sift")', 1)
    scene = SceneConfig()
    renderer = PosterRenderer(scene)
    goal = scene.T_world_desired
    state = {"T": goal @ make_T(np.eye(3), np.array([0.02, -0.01, -0.03])), "steps": 0}

    class Camera:
        def rgb(self):
            return renderer.render(state["T"]).rgb

        def depth(self):
            return renderer.render(state["T"]).depth

    class Robot:
        def roll_camera(self, angle_rad):
            state["T"] = state["T"] @ make_T(
                cv2.Rodrigues(np.array([0.0, 0.0, angle_rad]))[0], np.zeros(3)
            )

        def stop(self):
            raise AssertionError("the loop lost its pairs")

        def send_camera_twist(self, twist):
            state["T"] = apply_camera_twist(state["T"], twist, 1.0)  # dt = 1 s, as servo-sim
            state["steps"] += 1
            assert state["steps"] < 400, "the README's loop did not stop"

    names = {"desired_rgb": renderer.render(goal).rgb, "camera": Camera(), "robot": Robot()}
    exec(compile(code, "README.md", "exec"), names)
    t_err, r_err = pose_error(state["T"], goal)
    assert t_err < 0.002 and np.degrees(r_err) < 0.2


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("num_pairs", True, "num_pairs must be a positive integer, got True"),
        ("cutoff", "x", "cutoff must be in [0, 1], got 'x'"),
        ("cutoff", None, "cutoff must be in [0, 1], got None"),
    ],
)
def test_a_bad_pair_count_or_cutoff_is_refused(field, value, message):
    with pytest.raises(ConfigError) as e:
        CFG.replace(**{field: value})
    assert message in str(e.value)
    c = CFG.replace(num_pairs=np.int64(3), rotation_pairs=0)  # numpy integers are fine
    assert type(c.num_pairs) is int and c.rotation.scoring_pairs == 3


def test_two_pairs_match_but_never_steer(pair, cam):
    d, c, _ = pair
    vs = ViTVS(d, cam, CFG.replace(num_pairs=2))
    assert len(vs.match(c)) == 2
    with pytest.raises(ConfigError, match="an IBVS step needs at least 3 pairs"):
        vs.step(c, np.full(c.shape[:2], 0.6))


def test_clear_velocity_forgets_the_filter_but_not_the_pair_draw(pair, cam):
    d, c, _ = pair
    depth = np.full(c.shape[:2], 0.6)
    a, b = ViTVS(d, cam, CFG), ViTVS(d, cam, CFG)
    for vs in (a, b):
        vs.step(c, depth)
    b.clear_velocity()
    fresh = ViTVS(d, cam, CFG)
    fresh.match(c)  # the same draws so far as a and b
    ta, tb, tf = a.step(c, depth), b.step(c, depth), fresh.step(c, depth)
    np.testing.assert_allclose(tb.twist, tf.twist)  # no old velocity blended in
    assert not np.allclose(ta.twist, tb.twist)
    np.testing.assert_array_equal(tb.correspondences.current_px, ta.correspondences.current_px)


def test_depth_no_camera_measures_is_unknown_and_complex_depth_is_refused(pair, cam):
    d, c, _ = pair
    vs = ViTVS(d, cam, CFG)
    out = vs.step(c, np.full(c.shape[:2], 1e-310))  # denormal metres: no measurement
    assert not out.ok and out.status == "unknown_depth" and not out.twist.any()
    out = vs.step(c, lambda px: np.full(len(px), -0.6))  # a function's negatives: unknown
    assert not out.ok and out.status == "unknown_depth"
    with pytest.raises(ShapeError, match="complex"):
        vs.step(c, lambda px: np.full(len(px), 0.6 + 0.1j))
    assert vs.step(c, np.full(c.shape[:2], 0.6)).ok  # and the controller goes on


def test_a_misspelt_option_names_the_close_one_however_the_config_is_built():
    from vitvs_cli.config import ServoConfig

    for build in (lambda: ViTVSConfig(gian=0.1), lambda: CFG.replace(gian=0.1)):
        with pytest.raises(ConfigError, match=r"unknown option\(s\) gian \(did you mean gain\?\)"):
            build()
    with pytest.raises(ConfigError, match="did you mean method"):
        ServoConfig(metod="orb")


# A review's probes of the Python API (each one a defect once) --------------------------------
@pytest.mark.parametrize(
    "field, value",
    [
        ("unknown_depth_m", "abc"),
        ("unknown_depth_m", [1.0]),
        ("unknown_depth_m", True),
        ("rotation_margin", "abc"),
        ("rotation_margin", "0.1"),
        ("rotation_margin", [0.1]),
        ("round_pixels", "false"),
        ("gain", "0.5"),
    ],
)
def test_a_value_of_the_wrong_type_is_a_config_error_not_a_numpy_one(field, value):
    with pytest.raises(ConfigError, match=field.removeprefix("rotation_").split("_")[0]):
        ViTVSConfig(backbone="dense-sift", **{field: value})


def test_a_fraction_is_a_number():
    from fractions import Fraction

    assert ViTVSConfig(backbone="dense-sift", gain=Fraction(1, 2)).gain == Fraction(1, 2)


def test_pixel_error_is_over_the_pairs_the_law_steered_on(pair, cam):
    d, c, _ = pair
    depth = np.full(c.shape[:2], 0.6)
    depth[:, : c.shape[1] // 2] = np.nan  # the left half has no depth: those pairs are not used
    out = ViTVS(d, cam, CFG).step(c, depth)
    assert out.ok and 0 < out.ibvs.n_used < len(out.correspondences)
    c_ = out.correspondences
    dist = np.linalg.norm(c_.current_px - c_.desired_px, axis=1)
    assert out.pixel_error_px == pytest.approx(float(np.median(dist[out.ibvs.used])))


def test_the_desired_view_is_a_private_read_only_copy(pair, cam):
    d, c, _ = pair
    buf = d.copy()
    vs = ViTVS(buf, cam, CFG)
    buf[:] = c  # a camera driver reusing its frame buffer
    np.testing.assert_array_equal(vs.desired_rgb, d)
    assert not vs.desired_rgb.flags.writeable
    with pytest.raises(AttributeError, match="build a new ViTVS"):
        vs.desired_rgb = c


@pytest.mark.parametrize(
    "returns, needle",
    [
        (lambda n: np.full(n, 800, np.uint16), "integers"),
        (lambda n: None, "returned NoneType"),
        (lambda n: np.full((n, 2), 0.6), "shape"),
        (lambda n: np.full(n, 1e300), "beyond float32"),
    ],
    ids=["millimetres", "none", "two-columns", "huge"],
)
def test_a_depth_function_gets_the_checks_a_depth_array_gets(pair, cam, returns, needle):
    d, c, _ = pair
    vs = ViTVS(d, cam, CFG)
    with pytest.raises(ShapeError, match=needle):
        vs.step(c, lambda px: returns(len(px)))


def test_a_depth_function_in_millimetres_as_floats_warns(pair, cam):
    from vitvs_cli.errors import VitvsWarning

    d, c, _ = pair
    with pytest.warns(VitvsWarning, match="millimetres given as metres"):
        assert ViTVS(d, cam, CFG).step(c, lambda px: np.full(len(px), 800.0)).ok

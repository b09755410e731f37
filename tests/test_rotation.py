import cv2
import numpy as np
import pytest

from vitvs_cli import textures
from vitvs_cli.features import DenseExtractor
from vitvs_cli.rotation import candidate_angles, compensate_rotation, rotate_image


def test_candidate_angles():
    assert candidate_angles(4) == [0.0, 90.0, 180.0, -90.0]
    assert candidate_angles(8)[:3] == [0.0, 45.0, 90.0]
    for n in (0, 1, True, 2.0):
        with pytest.raises(Exception, match="at least 2"):
            candidate_angles(n)


def test_rotate_image_is_counter_clockwise():
    im = np.zeros((2, 3), np.uint8)
    im[0, 2] = 1  # top-right
    r = rotate_image(im, 90)
    assert r.shape == (3, 2) and r[0, 0] == 1  # right edge goes to the top: counter-clockwise
    assert rotate_image(rotate_image(im, 90), -90).tolist() == im.tolist()


def test_rotate_image_interpolates_grey_and_keeps_masks_binary():
    grey = np.tile(np.arange(0, 200, 2, dtype=np.uint8), (100, 1))  # even values only
    r = rotate_image(grey, 45, border=128)
    assert (r % 2 == 1).any()  # bilinear blends neighbours; nearest would keep them even
    m = rotate_image(grey > 100, 45)
    assert m.dtype == bool


# Three textures that differ in kind: the built-in poster, a coarser poster of another seed,
# and a smooth-noise-only texture with a few lines.
def _textures():
    a = cv2.resize(textures.poster(3), (640, 480), interpolation=cv2.INTER_AREA)
    b = cv2.resize(textures.poster(11, size=(384, 512)), (640, 480), interpolation=cv2.INTER_CUBIC)
    rng = np.random.default_rng(7)
    c = (textures._noise(rng, 480, 640) * 255).astype(np.uint8)
    for _ in range(40):
        p = tuple(int(x) for x in rng.integers(0, 480, 2))
        q = tuple(int(x) for x in rng.integers(0, 640, 2))
        cv2.line(c, p, q, tuple(int(x) for x in rng.integers(0, 256, 3)), 3)
    return {"poster": a, "coarse-poster": b, "noise-lines": c}


TEXTURES = _textures()


@pytest.mark.parametrize("name", list(TEXTURES))
def test_true_angle_wins(dense_sift, name):
    desired = TEXTURES[name]
    ex = DenseExtractor(dense_sift, beta=1)
    D = ex.describe([desired])
    for true in (0.0, 90.0, 180.0, -90.0):
        # the current view is the desired one rotated by -true: rotating back by +true fixes it
        current = rotate_image(desired, -true)
        res = compensate_rotation(ex, D, current)
        assert res.angle_deg == true, (name, true, res.scores)
        assert set(res.scores) == {0.0, 90.0, 180.0, -90.0}


# ---- scores, margin rule, no decision (issue 16) -------------------------------------------
import json  # noqa: E402

from vitvs_cli.config import ViTVSConfig  # noqa: E402
from vitvs_cli.errors import ConfigError  # noqa: E402
from vitvs_cli.features.sparse import SparseMatcher  # noqa: E402
from vitvs_cli.matching import Correspondences, MatchConfig, match_descriptors  # noqa: E402
from vitvs_cli.rotation import (  # noqa: E402
    SCORES,
    DenseCandidates,
    RotationConfig,
    RotationResult,
    RotationUndecidedError,
    SparseCandidates,
    fine_roll,
    fit_similarity,
    paper_score,
)


def _photo():
    """scikit-image's `coffee` photo when scikit-image is installed, else None."""
    try:
        import skimage.data
    except ImportError:
        return None
    return cv2.resize(skimage.data.coffee(), (640, 480), interpolation=cv2.INTER_AREA)


SCENES = {"poster": TEXTURES["poster"]}
if _photo() is not None:
    SCENES["coffee-photo"] = _photo()


def _turned(desired, true, residual):
    """The desired view as a camera rolled by -(true + residual) sees it: compensating by
    `true` leaves the small `residual`."""
    return rotate_image(desired, -(true + residual), border=128)


@pytest.fixture(scope="module")
def dense_matchers(dense_sift):
    ex = DenseExtractor(dense_sift, beta=1)
    return {k: DenseCandidates(ex, ex.describe([im])) for k, im in SCENES.items()}


@pytest.mark.parametrize("scene", list(SCENES))
@pytest.mark.parametrize("score", SCORES)
def test_every_score_recovers_each_quarter_turn_plus_residual_dense(dense_matchers, scene, score):
    desired = SCENES[scene]
    for true in (0.0, 90.0, 180.0, -90.0):
        for residual in (8.0, -8.0):
            res = compensate_rotation(
                dense_matchers[scene],
                _turned(desired, true, residual),
                config=RotationConfig(score),
            )
            assert res.decided and res.angle_deg == true, (scene, score, true, residual, res.scores)
            assert res.margin > 0
            assert res.candidates[true].margin > 0
            assert all(res.candidates[a].margin < 0 for a in res.candidates if a != true)


@pytest.mark.parametrize("scene", list(SCENES))
def test_geometric_recovers_each_quarter_turn_plus_residual_orb(scene):
    desired = SCENES[scene]
    sp = SparseMatcher("orb", 24)
    m = SparseCandidates(sp, sp.detect(desired))
    for true in (0.0, 90.0, 180.0, -90.0):
        for residual in (8.0, -8.0):
            res = compensate_rotation(
                m, _turned(desired, true, residual), config=RotationConfig("geometric")
            )
            assert res.decided and res.angle_deg == true, (scene, true, residual, res.scores)
            # the fitted similarity of the winner is the residual roll left to the servo
            assert res.candidates[true].fit_angle_deg == pytest.approx(residual, abs=2.0)


@pytest.mark.parametrize("scene", list(SCENES))
def test_fine_roll_recovers_the_residual_the_quarter_turn_leaves(dense_matchers, scene):
    desired = SCENES[scene]
    for true, residual in ((90.0, 20.0), (0.0, -12.0), (180.0, 5.0)):
        cfg = RotationConfig(fine=True)
        res = compensate_rotation(
            dense_matchers[scene], _turned(desired, true, residual), config=cfg
        )
        assert res.decided and res.angle_deg == true, (scene, true, residual, res.scores)
        f = res.fine
        assert f["kept"] and f["steps"][0]["pairs"] == res.pairs[true], f
        assert f["steps"][0]["inliers"] >= cfg.min_inliers
        # within a few degrees (on the photo the fit's consensus is the cup, which looks the
        # same at every roll: there it stops at the search step's 15 deg)
        assert f["residual_deg"] == pytest.approx(residual, abs=5.5), (scene, true, f)
        assert res.roll_deg == true + f["residual_deg"]
        assert res.to_dict()["roll_deg"] == res.roll_deg and res.to_dict()["fine"] == f
    # without it: the quarter turn alone, and the record says there was no fine roll
    res = compensate_rotation(dense_matchers["poster"], _turned(desired, 90.0, 20.0))
    assert res.fine is None and res.roll_deg == res.angle_deg and "fine" not in res.to_dict()


def test_a_fine_roll_whose_view_does_not_score_higher_is_not_kept(dense_matchers):
    d = SCENES["poster"]
    m = dense_matchers["poster"]
    pairs = compensate_rotation(m, d).matches[0.0]
    cfg = RotationConfig(fine=True)
    # pairs scrambled: no similarity has enough inliers, nothing is tried
    rng = np.random.default_rng(0)
    junk = Correspondences(pairs.desired_px, rng.permutation(pairs.current_px), pairs.similarity)
    f = fine_roll(m, d, 0.0, junk, cfg, 90.0)
    assert not f["kept"] and f["residual_deg"] == 0.0 and f["steps"][0]["fit_deg"] is None
    # the pairs of the exact view, turned by 10 deg: the fit says 10, but the view rolled by
    # it scores lower than the exact one, so it is not kept
    c, s_ = np.cos(np.deg2rad(10.0)), np.sin(np.deg2rad(10.0))
    centre = np.array([d.shape[1], d.shape[0]]) / 2.0
    turned = (pairs.current_px - centre) @ np.array([[c, -s_], [s_, c]]).T + centre
    f = fine_roll(m, d, 0.0, Correspondences(pairs.desired_px, turned, pairs.similarity), cfg, 90.0)
    step = f["steps"][0]
    assert abs(step["fit_deg"]) == pytest.approx(10.0, abs=0.5) and step["score"] < f["score"]
    assert not f["kept"] and f["residual_deg"] == 0.0


def test_fine_roll_options_are_checked():
    with pytest.raises(ConfigError, match="fine_threshold"):
        RotationConfig(fine=True, fine_threshold=0.0)
    with pytest.raises(ConfigError, match="fine_steps"):
        RotationConfig(fine=True, fine_steps=0)
    with pytest.raises(ConfigError, match="rotation_fine"):
        ViTVSConfig(rotation_fine="yes")


def test_the_fine_roll_is_the_default_where_it_was_measured():
    from vitvs_cli.config import GraspConfig, ServoConfig

    assert ViTVSConfig().fine_roll and ViTVSConfig(backbone="dense-sift").rotation.fine
    assert not ViTVSConfig(backbone="orb").fine_roll  # sparse baselines: not measured
    assert ViTVSConfig(backbone="dense-sift").resolved().rotation_fine is True  # spelled out
    assert not ViTVSConfig(rotation_fine=False).fine_roll
    # servo-sim: only where the rotation is compensated, so other rows record what they did
    assert ServoConfig(backbone="dense-sift").controller.rotation_fine is True
    for other in ("orb", "sift", "akaze", "dvs", "pbvs"):
        assert ServoConfig(method=other).controller.rotation_fine is False, other
    assert ServoConfig(rotation_compensation=False).controller.rotation_fine is False
    assert ServoConfig(rotation_fine=True, refine="none").label.count("fine roll") == 1
    for other in ("orb", "pbvs"):  # asked for where it cannot run: refused, never recorded
        with pytest.raises(ConfigError, match="--rotation-fine rolls after rotation comp"):
            ServoConfig(method=other, rotation_fine=True)
    with pytest.raises(ConfigError, match="--rotation-fine"):
        ServoConfig(rotation_compensation=False, rotation_fine=True)
    with pytest.raises(ConfigError, match="--refine local is the ViT-VS controller's"):
        ServoConfig(method="pbvs", refine="local")
    # grasp-sim: off unless asked for (README, "The fine roll")
    assert GraspConfig().controller.rotation_fine is False
    assert GraspConfig(rotation_fine=True).controller.rotation_fine is True


def test_orb_is_rotation_invariant_so_paper_and_buddies_cannot_decide():
    # ORB describes each keypoint in its own orientation: an exact quarter turn matches as
    # well as none, and a score that only counts or averages matches must say so.
    desired = TEXTURES["poster"]
    sp = SparseMatcher("orb", 24)
    m = SparseCandidates(sp, sp.detect(desired))
    for score in ("paper", "buddies"):
        res = compensate_rotation(m, rotate_image(desired, -90.0), config=RotationConfig(score))
        assert not res.decided or res.recheck, (score, res.scores)


def _decoy(desired, tile=120, seed=0):
    """The left `tile` columns of the desired view in place (consistent), the rest of the
    view as tiles each turned by a half turn and shuffled: under the 180 deg candidate every
    tile is upright again, so it has many best buddies, but no single similarity fits them."""
    rng = np.random.default_rng(seed)
    h, w = desired.shape[:2]
    cur = np.full_like(desired, 128)
    cur[:, :tile] = desired[:, :tile]
    src = [(y, x) for y in range(0, h - tile + 1, tile) for x in range(tile, w - tile + 1, tile)]
    dst = [src[i] for i in rng.permutation(len(src))]
    for (y, x), (yd, xd) in zip(src, dst, strict=True):
        cur[yd : yd + tile, xd : xd + tile] = np.rot90(desired[y : y + tile, x : x + tile], 2)
    return cur


def test_geometric_rejects_a_planted_half_turned_decoy(dense_matchers):
    cur = _decoy(TEXTURES["poster"])
    m = dense_matchers["poster"]
    no_fallback = {"fallback_angles": 0}
    buddies = compensate_rotation(m, cur, config=RotationConfig("buddies", **no_fallback))
    assert buddies.angle_deg == 180.0  # the decoy works: more best buddies at 180 deg
    geo = compensate_rotation(m, cur, config=RotationConfig("geometric", **no_fallback))
    assert geo.decided and geo.angle_deg == 0.0, geo.scores
    c = geo.candidates
    assert c[180.0].pairs > c[0.0].pairs and c[180.0].inliers < c[0.0].inliers / 2


class FakeMatcher:
    """Known pairs per angle (angles not listed: none); records which angles were asked."""

    selection, population = "random", 100

    def __init__(self, pairs):
        self.pairs, self.asked = pairs, []

    def match_angles(self, current, angles, current_mask=None, keep_size=True):
        self.asked += list(angles)
        return {a: self.pairs.get(a, Correspondences.empty()) for a in angles}


def _pairs(n, sim=0.9, seed=0, angle_deg=0.0):
    """n pairs related by a rotation of angle_deg (counter-clockwise as displayed)."""
    rng = np.random.default_rng(seed)
    cur = rng.uniform(0, 400, (n, 2))
    a = np.deg2rad(-angle_deg)  # image axes, v down
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    des = (cur - 200) @ R.T + 200
    return Correspondences(des, cur, np.full(n, sim), n)


def test_margin_rule_fires_on_a_tie_and_tries_eight_angles():
    tie = FakeMatcher({0.0: _pairs(40), 90.0: _pairs(40, seed=1), 180.0: _pairs(10, 0.5)})
    res = compensate_rotation(tie, None, config=RotationConfig("paper"))
    assert sorted(tie.asked) == sorted(candidate_angles(8))  # 4, then the 4 missing
    assert res.recheck and not res.decided and "tie" in res.status
    assert set(res.scores) == set(candidate_angles(8))
    with pytest.raises(RotationUndecidedError, match="tie"):
        res.require()
    # a fallback angle that wins breaks the tie: a decision, flagged for a later re-check
    broken = FakeMatcher({0.0: _pairs(40), 90.0: _pairs(40, seed=1), 45.0: _pairs(40, 0.95)})
    res = compensate_rotation(broken, None, config=RotationConfig("paper"))
    assert res.decided and res.recheck and res.angle_deg == 45.0


def test_margin_rule_threshold_is_relative_and_per_score():
    near = FakeMatcher({0.0: _pairs(100), 90.0: _pairs(95, seed=1)})  # 5 % apart
    res = compensate_rotation(near, None, config=RotationConfig("buddies"))  # default 0.15
    assert res.recheck and res.decided and res.angle_deg == 0.0
    assert res.margin == pytest.approx(0.05)
    near.asked = []
    res = compensate_rotation(near, None, config=RotationConfig("buddies", margin=0.01))
    assert not res.recheck and near.asked == candidate_angles(4)


def test_black_image_is_no_decision_not_zero_degrees(dense_matchers):
    black = np.zeros((480, 640, 3), np.uint8)
    for score in SCORES:
        res = compensate_rotation(dense_matchers["poster"], black, config=RotationConfig(score))
        assert not res.decided and res.status.startswith("no decision"), (score, res.scores)
        assert res.angle_deg == 0.0 and res.recheck
        doc = json.dumps(res.to_dict(), allow_nan=False)  # JSON-safe: no NaN / Infinity
        assert json.loads(doc)["decided"] is False
        with pytest.raises(RotationUndecidedError):
            res.require()


def test_to_dict_is_json_safe_and_reports_every_candidate(dense_matchers):
    desired = TEXTURES["poster"]
    res = compensate_rotation(
        dense_matchers["poster"], _turned(desired, 90.0, 5.0), config=RotationConfig("geometric")
    )
    d = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert d["angle_deg"] == 90.0 and d["score"] == "geometric" and d["decided"] is True
    assert set(d["candidates"]) == {"0", "90", "180", "-90"}
    assert d["pairs"]["90"] == d["candidates"]["90"]["pairs"] == len(res.matches[90.0])
    assert d["candidates"]["90"]["margin"] > 0 > d["candidates"]["0"]["margin"]


def test_paper_score_is_the_controllers_own_draw_of_k_pairs(dense_sift):
    desired = TEXTURES["poster"]
    ex = DenseExtractor(dense_sift, beta=1)
    D = ex.describe([desired])
    C = ex.describe([_turned(desired, 0.0, 6.0)])
    all_pairs = match_descriptors(D, C, MatchConfig(num_pairs=10_000))
    for k in (24, 48):
        ref = match_descriptors(D, C, MatchConfig(num_pairs=k), np.random.default_rng(3))
        assert paper_score(all_pairs, k, "random", seed=3) == pytest.approx(ref.mean_similarity)
    assert paper_score(all_pairs, 5, "best") == pytest.approx(all_pairs.similarity[:5].mean())
    assert paper_score(Correspondences.empty(), 48) == float("-inf")


@pytest.mark.parametrize("method", ["bounded", "opencv"])
def test_fit_similarity_finds_a_planted_rotation_among_outliers(method):
    good = _pairs(60, angle_deg=20.0, seed=4)
    rng = np.random.default_rng(5)
    bad = Correspondences(rng.uniform(0, 400, (60, 2)), rng.uniform(0, 400, (60, 2)), np.ones(60))
    both = Correspondences(
        np.vstack([good.desired_px, bad.desired_px]),
        np.vstack([good.current_px, bad.current_px]),
        np.ones(120),
    )
    inl, ang, scale = fit_similarity(both, 4.0, method)
    assert 60 <= inl <= 66 and ang == pytest.approx(20.0, abs=0.5) and scale == pytest.approx(1.0)
    assert fit_similarity(both, 4.0, method) == (inl, ang, scale)  # repeatable


def test_rotation_config_rejects_bad_values():
    with pytest.raises(Exception, match="unknown rotation score"):
        RotationConfig("best")
    with pytest.raises(Exception, match="margin"):
        RotationConfig(margin=1.5)
    with pytest.raises(Exception, match="RANSAC"):
        RotationConfig(ransac="lmeds")


def test_old_result_constructor_still_works():
    r = RotationResult(90.0, {0.0: 0.5, 90.0: 0.7}, {0.0: _pairs(3), 90.0: _pairs(4)})
    assert r.decided and r.pairs == {0.0: 3, 90.0: 4} and r.to_dict()["scores"]["90"] == 0.7


def test_rotate_image_keep_size_turns_within_the_frame():
    im = np.zeros((4, 6), np.uint8)
    im[1, 5] = 200  # right end of the long side
    r = rotate_image(im, 90, border=7, keep_size=True)
    assert r.shape == (4, 6) and r[0, 0] == 7  # uncovered corners: the border value
    assert rotate_image(im, 180, keep_size=True).tolist() == np.rot90(im, 2).tolist()


# ---- the rotate command (issue 16) ----------------------------------------------------------
def _cli(argv, capsys):
    from vitvs_cli.cli import main

    with pytest.raises(SystemExit) as e:
        main(argv)
    out = capsys.readouterr()
    return e.value.code, out.out, out.err


def _strict_json(text: str):
    def refuse(token):
        raise ValueError(f"non-strict JSON constant {token}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture
def images(tmp_path):
    from vitvs_cli.io import write_image

    desired = TEXTURES["poster"]
    write_image(tmp_path / "d.png", desired)
    write_image(tmp_path / "r.png", _turned(desired, 180.0, 4.0))
    write_image(tmp_path / "black.png", np.zeros_like(desired))
    return tmp_path


@pytest.mark.parametrize("score", SCORES)
def test_rotate_writes_score_pairs_and_margin_per_candidate(images, capsys, score):
    out = images / f"{score}.json"
    argv = ["rotate", str(images / "d.png"), str(images / "r.png"), "--backbone", "dense-sift"]
    code, text, err = _cli([*argv, "--rotation-score", score, "-o", str(out)], capsys)
    assert code == 0, err
    doc = _strict_json(out.read_text())
    assert doc["angle_deg"] == 180.0 and doc["decided"] and doc["score"] == score
    assert doc["config"]["controller"]["rotation_score"] == score
    for a in ("0", "90", "180", "-90"):
        c = doc["candidates"][a]
        assert {"score", "pairs", "margin"} <= set(c) and c["pairs"] == doc["pairs"][a]
    assert doc["candidates"]["180"]["margin"] > 0
    assert f"best rotation 180 deg, {score} score" in text


def test_rotate_without_a_decision_fails_with_one_line_and_writes_nothing(images, capsys):
    out = images / "black.json"
    argv = ["rotate", str(images / "d.png"), str(images / "black.png"), "--backbone"]
    code, text, err = _cli([*argv, "dense-sift", "-o", str(out)], capsys)
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1 and "no decision" in lines[0], err
    assert "deg" not in text and not out.exists()


@pytest.mark.parametrize(
    "extra,needle",
    [
        (["--rotation-score", "votes"], "unknown rotation score 'votes'"),
        (["--rotation-margin", "1.5"], "rotation margin must be in [0, 1)"),
        (["--rotation-pairs", "-3"], "--rotation-pairs must be an integer >= 0"),
    ],
)
def test_rotate_bad_rotation_options_give_one_line_errors(images, capsys, extra, needle):
    argv = ["rotate", "--backbone", "dense-sift", "-o", str(images / "x.json"), *extra]
    code, _, err = _cli(argv, capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and needle in lines[0], err

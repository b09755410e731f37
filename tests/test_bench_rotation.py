"""commands/bench_rotation.py: the wrong-turn test, and both ways of deciding."""

from __future__ import annotations

import json

import pytest
from conftest import load_script

from vitvs_cli.features.sparse import SparseMatcher
from vitvs_cli.geometry import closest_roll_deg, roll, wrap_deg
from vitvs_cli.rotation import RotationConfig, SparseCandidates, compensate_rotation
from vitvs_cli.sim.poster import PosterRenderer
from vitvs_cli.sim.scene import SceneConfig
from vitvs_cli.sim.servo_run import RolledViews

bench = load_script("bench_rotation")


def test_wrong_turn_is_more_than_45_degrees_off_with_wrap():
    assert not bench.is_wrong(90.0, 50.0)
    assert bench.is_wrong(90.0, 44.0)
    assert not bench.is_wrong(180.0, -170.0)  # 10 degrees apart across the wrap
    assert bench.is_wrong(0.0, -135.0)


@pytest.fixture(scope="module")
def orb_candidates():
    scene = SceneConfig()
    renderer = PosterRenderer(scene)
    T_goal = scene.T_world_desired
    sp = SparseMatcher("orb", 24, features="authors")
    inner = SparseCandidates(sp, sp.detect(renderer.render(T_goal, grey=True).image))
    return renderer, T_goal, inner


@pytest.mark.parametrize("true_roll", [90.0, -90.0, 180.0])
def test_both_ways_find_a_quarter_turn_with_the_geometric_score(orb_candidates, true_roll):
    renderer, T_goal, inner = orb_candidates
    T = T_goal @ roll(-true_roll - 10.0)  # 10 degrees past the quarter turn
    truth = closest_roll_deg(T, T_goal)
    cfg = RotationConfig(score="geometric")
    rolled = bench.CachedMatcher(RolledViews(inner, renderer, True), by_size=False)
    by_roll = compensate_rotation(rolled, T, config=cfg)
    image = bench.CachedMatcher(inner)
    by_image = compensate_rotation(image, renderer.render(T, grey=True).image, config=cfg)
    for res in (by_roll, by_image):
        assert res.decided
        assert not bench.is_wrong(res.angle_deg, truth)
        assert wrap_deg(res.angle_deg - true_roll) == pytest.approx(0.0, abs=1e-9)


def test_roll_cache_ignores_the_quarter_turn_size(orb_candidates):
    renderer, T_goal, inner = orb_candidates
    calls = []

    class Counting:
        selection, population = inner.selection, inner.population

        def match_angles(self, current, angles, current_mask=None, keep_size=True):
            calls.append(list(angles))
            return RolledViews(inner, renderer, True).match_angles(
                current, angles, current_mask, keep_size
            )

    m = bench.CachedMatcher(Counting(), by_size=False)
    m.match_angles(T_goal, [0.0, 90.0], None, True)
    m.match_angles(T_goal, [0.0, 90.0], None, False)  # no new matching
    assert calls == [[0.0, 90.0]]
    m2 = bench.CachedMatcher(Counting(), by_size=True)
    m2.match_angles(T_goal, [0.0], None, True)
    m2.match_angles(T_goal, [0.0], None, False)
    assert calls[1:] == [[0.0], [0.0]]


def test_variants_per_way():
    image = bench.variants([24, 48], ["paper", "geometric"], "image", None)
    roll_ = bench.variants([24, 48], ["paper", "geometric"], "roll", None)
    assert list(image) == ["paper K=24", "paper K=48", "geometric"]
    assert image["paper K=48"].scoring_pairs == 48
    assert image["paper K=24"].fallback_angles == 8
    assert roll_["paper K=24"].fallback_angles == 0  # as servo_run.compensate_by_roll
    assert roll_["geometric"].fallback_angles == 8


def test_bad_options_are_refused():
    for argv in (["--ways", "camera"], ["--ks", "0"], ["--ks", "x"], ["--poses", "0"]):
        with pytest.raises(SystemExit):
            bench.parse_args(argv)


def test_main_writes_every_choice(tmp_path, capsys):
    out = tmp_path / "rot.json"
    bench.main(
        ["--poses", "2", "--backbones", "orb", "--ks", "24", "--scores", "paper,geometric"]
        + ["--out", str(out)]
    )
    data = json.loads(out.read_text())
    assert {(r["way"], r["score"]) for r in data["rows"]} == {
        (w, s) for w in ("image", "roll") for s in ("paper K=24", "geometric")
    }
    assert len(data["records"]) == 4  # 2 poses x 2 ways
    for rec in data["records"]:
        for k in ("paper K=24", "geometric"):
            assert rec[k]["wrong"] == bench.is_wrong(rec[k]["angle_deg"], rec["true_roll_deg"])
    assert "| orb | none | roll | geometric |" in capsys.readouterr().out

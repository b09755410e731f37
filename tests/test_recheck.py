"""Issue 16: the simulators' re-check of the roll once the feature error stops falling."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from vitvs_cli.cli import main
from vitvs_cli.config import ServoConfig, ViTVSConfig
from vitvs_cli.errors import ConfigError
from vitvs_cli.rotation import (
    CandidateScore,
    Recheck,
    RecheckConfig,
    RotationConfig,
    RotationResult,
    error_plateaued,
)


def force_no_roll_first(ctrl) -> list:
    """Make the controller's first rotation decision "no roll" (what it would have chosen is
    kept in the returned list, one angle per call); later decisions are its own."""
    decide = ctrl.compensate_rotation
    calls: list = []

    def forced(rgb, mask=None):
        res = decide(rgb, mask)
        calls.append(res.angle_deg)
        return replace(res, angle_deg=0.0) if len(calls) == 1 else res

    ctrl.compensate_rotation = forced
    return calls


# the plateau rule -------------------------------------------------------------------------


def test_a_falling_error_has_not_plateaued():
    e = 2.0 * 0.97 ** np.arange(60)  # 3% per step: 26% over a window of 10
    assert not error_plateaued(e, 10, 0.05)
    assert not error_plateaued(e, 40, 0.05)


def test_a_flat_error_after_a_fall_has_plateaued():
    e = np.r_[2.0 * 0.9 ** np.arange(20), np.full(10, 2.0 * 0.9**19)]
    assert error_plateaued(e, 10, 0.05)
    assert not error_plateaued(e[:-1], 10, 0.05)  # the window still holds a falling step


def test_the_plateau_threshold_is_relative_to_the_best_before_the_window():
    before = [3.0, 1.0, 2.0]  # best before: 1.0
    assert error_plateaued([*before, 0.96, 1.5], 2, 0.05)  # 4% below: not enough
    assert not error_plateaued([*before, 0.94, 1.5], 2, 0.05)  # 6% below: still falling
    assert error_plateaued([*before, 1.0, 1.0], 2, 0.0)


def test_the_plateau_rule_needs_data_and_skips_steps_without_a_result():
    nan = float("nan")
    assert not error_plateaued([1.0, 1.0], 2, 0.05)  # nothing before the window
    assert not error_plateaued([nan, 1.0, 1.0], 2, 0.05)  # nothing finite before it
    assert not error_plateaued([1.0, nan, nan], 2, 0.05)  # nothing finite in it
    assert error_plateaued([1.0, nan, 1.0], 2, 0.05)
    assert not error_plateaued([1.0, nan, 0.5], 2, 0.05)


# the re-check's state ---------------------------------------------------------------------
def _result(angle, margin, recheck=False, fit=None, decided=True):
    cands = {a: CandidateScore(a, 0.5 if a == angle else 0.1, 100) for a in (0.0, 90.0)}
    cands[angle] = CandidateScore(angle, 0.5, 100, 0.4, 50, fit, 1.0)
    scores = {a: c.score for a, c in cands.items()}
    return RotationResult(angle, scores, {}, "geometric", cands, margin, recheck, decided)


STUCK = [1.0, 0.9, 0.85, 0.86, 0.84, 0.85]  # stuck at 85% of the first error


def test_due_once_stuck_above_the_floor_and_at_most_max_rechecks():
    rc = RotationConfig(score="geometric")
    r = Recheck(RecheckConfig("always", window=3, floor=0.25), rc, _result(0.0, 0.9))
    assert not r.due(STUCK[:3]) and r.due(STUCK)
    assert r.decide(_result(0.0, 0.9), STUCK) == 0.0  # 0 wins: no roll
    ev = r.events[-1]
    assert ev["iteration"] == 6 and ev["rolled"] is False and ev["roll_deg"] == 0.0
    assert not r.due([*STUCK, 0.85, 0.85, 0.85, 0.85])  # max_rechecks = 1 used up
    r2 = Recheck(RecheckConfig("always", window=3, max_rechecks=2), rc, _result(0.0, 0.9))
    r2.decide(_result(0.0, 0.9), STUCK)
    assert not r2.due([*STUCK, 0.85])  # a fresh window after a re-check
    assert r2.due([*STUCK, 0.85, 0.85, 0.85, 0.85])


def test_the_floor_keeps_a_converging_run_from_being_rechecked():
    rc = RotationConfig(score="geometric")
    low = [1.0, 0.5, 0.2, 0.1, 0.1, 0.1, 0.1]  # plateaued at 10% of the first error
    assert error_plateaued(low, 3, 0.05)
    assert not Recheck(RecheckConfig("always", window=3, floor=0.25), rc, _result(0.0, 1)).due(low)
    assert Recheck(RecheckConfig("always", window=3, floor=0.0), rc, _result(0.0, 1)).due(low)


def test_margin_mode_is_armed_only_when_the_margin_rule_fired():
    rc = RotationConfig(score="geometric")
    cfg = RecheckConfig("margin", window=3)
    assert not Recheck(cfg, rc, _result(0.0, 0.9, recheck=False)).due(STUCK)
    assert Recheck(cfg, rc, _result(0.0, 0.1, recheck=True)).due(STUCK)
    assert Recheck(cfg, rc, _result(0.0, float("nan"), decided=False)).due(STUCK)
    assert not Recheck(RecheckConfig("off"), rc, _result(0.0, 0.1, True)).due(STUCK)


def test_a_winning_turn_rolls_by_its_angle_plus_the_residual_of_its_fit():
    rc = RotationConfig(score="geometric")  # margin threshold 0.25
    r = Recheck(RecheckConfig("always", window=3), rc, _result(0.0, 0.9))
    assert r.decide(_result(90.0, 0.6, fit=-3.5), STUCK) == pytest.approx(86.5)
    ev = r.events[-1]
    assert ev["rolled"] and ev["residual_deg"] == -3.5 and ev["angle_deg"] == 90.0
    assert ev["candidates"]["90"]["fit_angle_deg"] == -3.5  # the whole decision is recorded
    r = Recheck(RecheckConfig("always", window=3), rc, _result(0.0, 0.9))
    assert r.decide(_result(90.0, 0.2, fit=1.0), STUCK) == 0.0  # within the margin: no roll
    r = Recheck(RecheckConfig("always", window=3), rc, _result(0.0, 0.9))
    assert r.decide(_result(90.0, 0.6, decided=False), STUCK) == 0.0


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"mode": "sometimes"}, "off, margin, always"),
        ({"window": 0}, "window"),
        ({"window": 2.5}, "window"),
        ({"max_rechecks": 0}, "max_rechecks"),
        ({"min_drop": 1.0}, "min_drop"),
        ({"floor": -0.1}, "floor"),
    ],
)
def test_bad_recheck_options_are_config_errors(kw, needle):
    with pytest.raises(ConfigError, match=needle):
        RecheckConfig(**kw)


# configuration ------------------------------------------------------------------------------
def test_the_recheck_shows_in_the_config_and_the_label_when_not_default():
    base = ServoConfig(backbone="dense-sift", refine="none")
    assert base.controller.rotation_recheck == "off" and "recheck" not in base.label
    on = ServoConfig(backbone="dense-sift", refine="none", rotation_recheck="margin")
    assert on.to_dict()["rotation_recheck"] == "margin"
    assert on.to_dict()["rotation_recheck_window"] == ViTVSConfig.rotation_recheck_window
    assert on.label == base.label.replace(" unperturbed", " recheck margin unperturbed")
    w = ServoConfig(backbone="dense-sift", rotation_recheck="always", rotation_recheck_window=12)
    assert "recheck always (window 12)" in w.label
    assert w.controller.recheck == RecheckConfig("always", window=12)
    off = ServoConfig(backbone="dense-sift", rotation_recheck="always", rotation_compensation=False)
    assert "recheck" not in off.label
    with pytest.raises(ConfigError, match="re-check must be one of"):
        ServoConfig(rotation_recheck="yes")


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["servo-sim", "--rotation-recheck", "sometimes"], "re-check must be one of"),
        (["servo-sim", "--rotation-recheck", "always", "--rotation-recheck-window", "0"], "window"),
        (
            ["servo-sim", "--rotation-recheck", "always", "--no-rotation-compensation"],
            "needs --method vitvs",
        ),
        (["servo-sim", "--rotation-recheck", "always", "--method", "orb"], "needs --method vitvs"),
        (
            ["grasp-sim", "--rotation-recheck", "margin", "--no-rotation-compensation"],
            "needs rotation compensation",
        ),
        (["grasp-sim", "--rotation-recheck", "never"], "re-check must be one of"),
    ],
)
def test_bad_recheck_options_give_one_line_errors(argv, needle, tmp_path, capfd, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        main(
            [
                *argv,
                "--backbone",
                "dense-sift",
                "--poses" if argv[0] == "servo-sim" else "--trials",
                "1",
                "--out",
                str(tmp_path / "o"),
                "--no-progress",
            ]
        )
    err = capfd.readouterr().err
    assert e.value.code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vitvs: error: "), err
    assert needle in lines[0]
    assert not (tmp_path / "o").exists()


# servo-sim --------------------------------------------------------------------------------
def test_servo_sim_recheck_rolls_back_a_wrong_quarter_turn():
    from vitvs_cli.geometry import closest_roll_deg
    from vitvs_cli.sim.scene import load_scene
    from vitvs_cli.sim.servo_run import World, roll, run_one

    # Start rolled by -90 deg and force the initial decision to "no roll": dense-SIFT cannot
    # match across the quarter turn, the error stops falling, and the re-check must find the
    # turn from the current view and roll the camera by it.
    cfg = ServoConfig(
        backbone="dense-sift",
        protocol="strict",
        max_iterations=45,
        divergence_factor=50.0,  # keep the lost run going until it plateaus
        rotation_score="geometric",
        rotation_recheck="always",
        rotation_recheck_window=10,
    )
    world = World(load_scene(), cfg)
    T = world.T_goal @ roll(-90.0)
    T[:3, 3] += [0.04, -0.03, 0.05]
    calls = force_no_roll_first(world.controller(0))
    out = run_one(world, 0, T)
    r = out.record
    assert calls[0] == 90.0  # what compensation would have chosen
    assert r["rotation"]["angle_deg"] == 0.0  # the record holds the forced decision
    rc = r["rotation"]["rechecks"]
    assert rc["mode"] == "always" and rc["armed"] and len(rc["events"]) == 1
    ev = rc["events"][0]
    assert ev["rolled"] and ev["angle_deg"] == 90.0, ev
    assert abs(ev["roll_deg"] - ev["ideal_deg"]) < 5.0, ev
    assert ev["iteration"] >= 11 and ev["scores"]["90"] is not None
    # the pose after that iteration is the rolled one; afterwards the roll is all but gone
    it = ev["iteration"]
    poses = out.arrays["poses"]  # start, rolled start (here: not rolled), then per step
    assert abs(closest_roll_deg(poses[it + 1], world.T_goal)) < 5.0
    assert abs(closest_roll_deg(poses[it], world.T_goal)) > 60.0
    assert r["end_error_deg"] < 0.2 * r["initial_error_deg"], r  # and the servo goes on
    json.dumps(r["rotation"], allow_nan=False)  # a JSON-safe record


# grasp-sim --------------------------------------------------------------------------------
def test_grasp_sim_recheck_rolls_the_wrist_by_the_winning_turn():
    pytest.importorskip("pybullet")
    import torch

    from vitvs_cli.config import GraspConfig
    from vitvs_cli.sim.grasp.scene import default_scene
    from vitvs_cli.sim.grasp.trial import Session, run_trial, trial_plan

    # car_blue, trial 0: the instance lies about 165 deg turned; force the initial decision
    # to "no roll", and the re-check must roll the wrist by a half turn once the error is flat
    sc = default_scene("grasp").with_trials(1).select(None, ["car_blue"])
    sc = sc.with_overrides("control", max_iterations=25)
    cfg = GraspConfig.for_scene(
        sc,
        backbone="dense-sift",
        renderer="tiny",
        rotation_recheck="always",
        rotation_recheck_window=8,
    )
    threads = torch.get_num_threads()
    session = Session(sc, cfg)
    try:
        spec = trial_plan(sc)[0]
        force_no_roll_first(session.desired[spec.category].controller)
        out = run_trial(session, spec)
    finally:
        session.close()
        torch.set_num_threads(threads)
    rot = out.record.rotation
    assert rot["angle_deg"] == 0.0 and abs(rot["ideal_deg"]) > 135.0, rot
    (ev,) = rot["rechecks"]["events"]
    assert ev["rolled"] and abs(ev["roll_deg"]) == 180.0 and ev["reached"], ev
    assert ev["error_deg"] < 45.0 and ev["iteration"] > 8
    # the camera pose after that step is the rolled one: within 45 deg of the ideal roll
    from vitvs_cli.geometry import closest_roll_deg

    poses, T_ideal = out.arrays["camera_poses"], out.arrays["T_world_ideal"]
    i = ev["iteration"] + 1  # start, rolled start (not rolled here), then one per step
    assert abs(closest_roll_deg(poses[i - 1], T_ideal)) > 135.0
    assert abs(closest_roll_deg(poses[i], T_ideal)) < 45.0

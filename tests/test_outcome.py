"""grasp-sim outcomes: the order of failure reasons, tolerances, TCP error and tilt."""

from __future__ import annotations

import numpy as np
import pytest

from vitvs_cli.errors import ConfigError
from vitvs_cli.sim.grasp.outcome import (
    FAILURE_REASONS,
    GraspLog,
    Tolerances,
    approach_tilt_deg,
    diverging,
    judge,
    symmetric_angle_deg,
    tcp_error,
)

#: A trial that succeeds; each row below changes some of it.
GOOD = {
    "servo_stop": "settled",
    "roll_error_deg": 3.0,
    "grasp_symmetry": 1,
    "arm_fault": False,
    "attempted": True,
    "tcp_error_m": 0.008,
    "tilt_deg": 2.0,
    "fingers_after_close": 2,
    "lift_height_m": 0.12,
    "fingers_after_hold": 2,
}


@pytest.mark.parametrize(
    "change, reason",
    [
        ({}, None),
        # each reason alone
        ({"servo_stop": "lost", "attempted": False, "tcp_error_m": None}, "lost"),
        ({"servo_stop": "diverged"}, "diverged"),
        ({"servo_stop": "max_iterations"}, "not_converged"),
        ({"roll_error_deg": 170.0, "tcp_error_m": 0.06}, "wrong_rotation"),
        ({"arm_fault": True, "tcp_error_m": 0.3}, "arm_limit"),
        ({"tcp_error_m": 0.03, "fingers_after_close": 0, "lift_height_m": 0.0}, "missed"),
        ({"fingers_after_close": 0, "fingers_after_hold": 0, "lift_height_m": 0.0}, "missed"),
        ({"fingers_after_hold": 1, "lift_height_m": 0.01}, "slipped"),
        ({"lift_height_m": 0.049}, "slipped"),
        # the first that applies wins
        ({"servo_stop": "lost", "roll_error_deg": 170.0, "arm_fault": True}, "lost"),
        ({"servo_stop": "diverged", "roll_error_deg": 170.0}, "diverged"),
        ({"servo_stop": "max_iterations", "roll_error_deg": 170.0}, "not_converged"),
        ({"roll_error_deg": 90.0, "arm_fault": True}, "wrong_rotation"),
        ({"arm_fault": True, "fingers_after_close": 0}, "arm_limit"),
        ({"tilt_deg": 12.0, "fingers_after_hold": 0}, "missed"),
        # symmetric grasps are never "wrong_rotation"
        ({"roll_error_deg": 170.0, "grasp_symmetry": 0, "fingers_after_hold": 0}, "slipped"),
        ({"roll_error_deg": 178.0, "grasp_symmetry": 2, "fingers_after_hold": 0}, "slipped"),
        ({"roll_error_deg": 90.0, "grasp_symmetry": 2, "fingers_after_hold": 0}, "wrong_rotation"),
        ({"roll_error_deg": 120.0, "grasp_symmetry": 0, "servo_stop": "lost"}, "lost"),
        # success needs all three criteria: a lifted object alone is not enough
        ({"servo_stop": "max_iterations"}, "not_converged"),
        ({"tcp_error_m": 0.021}, "missed"),
        ({"tilt_deg": 10.5}, "missed"),
        # a turned camera only names a failure: grasped within tolerance and held is success
        ({"roll_error_deg": 60.0}, None),
    ],
)
def test_failure_reason_is_the_first_that_applies(change, reason):
    out = judge(GraspLog(**{**GOOD, **change}))
    assert out.failure_reason == reason
    assert out.success == (reason is None)
    assert reason is None or reason in FAILURE_REASONS


def test_a_tilted_lifted_grasp_is_not_a_success_but_its_criteria_say_why():
    out = judge(GraspLog(**{**GOOD, "tilt_deg": 25.0}))
    assert (out.converged, out.within_tolerance, out.lifted, out.held) == (True, False, True, True)
    assert out.to_dict()["failure_reason"] == "missed"


def test_tolerances_are_configurable_and_checked():
    log = GraspLog(**{**GOOD, "tcp_error_m": 0.03})
    assert judge(log).failure_reason == "missed"
    assert judge(log, Tolerances(tcp_position_m=0.04)).success
    with pytest.raises(ConfigError, match="tilt_deg"):
        Tolerances(tilt_deg=0.0)
    with pytest.raises(ConfigError, match="servo_stop"):
        GraspLog(servo_stop="timeout")
    with pytest.raises(ConfigError, match="grasp_symmetry"):
        GraspLog(servo_stop="settled", grasp_symmetry=-1)


@pytest.mark.parametrize(
    "err, sym, expect",
    [(170.0, 1, 170.0), (-170.0, 1, 170.0), (190.0, 1, 170.0), (170.0, 2, 10.0),
     (95.0, 2, 85.0), (100.0, 0, 0.0), (45.0, 4, 45.0), (80.0, 4, 10.0)],
)  # fmt: skip
def test_symmetric_angle(err, sym, expect):
    assert symmetric_angle_deg(err, sym) == pytest.approx(expect)


def _rz(deg):
    a = np.deg2rad(deg)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return T


def _rx(deg):
    a = np.deg2rad(deg)
    T = np.eye(4)
    T[1:3, 1:3] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return T


def test_tcp_error_and_tilt_of_known_poses():
    grasp = np.diag([1.0, -1.0, -1.0, 1.0])  # approach straight down
    grasp[:3, 3] = (0.5, 0.1, 0.05)
    tcp = grasp @ _rx(7.0)  # tilted 7 deg about the gripper's x
    tcp[:3, 3] += (0.012, -0.009, 0.0)  # 15 mm off
    d, tilt = tcp_error(tcp, grasp)
    assert d == pytest.approx(0.015)
    assert tilt == pytest.approx(7.0)
    # a turn about the approach axis is no tilt; a half turn of the approach axis is 180
    assert approach_tilt_deg(grasp @ _rz(73.0), grasp) == pytest.approx(0.0, abs=1e-6)
    assert approach_tilt_deg(grasp @ _rx(180.0), grasp) == pytest.approx(180.0)


def test_roll_error_of_a_camera_turned_about_its_optical_axis():
    # grasp-sim's roll error is geometry's closest roll (one definition for both sims)
    from vitvs_cli.geometry import closest_roll_deg as roll_error_deg

    ideal = np.diag([1.0, -1.0, -1.0, 1.0])
    for a in (0.0, 30.0, -120.0, 179.0):
        assert roll_error_deg(ideal @ _rz(-a), ideal) == pytest.approx(a)
    # a tilt alone rolls nothing
    assert roll_error_deg(ideal @ _rx(15.0), ideal) == pytest.approx(0.0, abs=1e-9)


def test_diverging_needs_a_sustained_growing_error():
    calm = [10.0, 8.0, 6.0, 5.0, 5.0, 4.0, 4.0, 4.0]
    assert not diverging(calm, window=4)
    grow = [10.0, 8.0, 6.0, 5.0, 11.0, 13.0, 16.0, 20.0]
    assert diverging(grow, window=4, factor=2.0)
    assert not diverging(grow, window=4, factor=4.5)
    assert not diverging([*grow[:-1], float("nan")], window=4)
    assert not diverging(grow[:4], window=4)


def test_diverging_needs_the_error_back_above_a_share_of_where_it_started():
    # near the goal the best error can be 0 (pairs on a still background without a mask):
    # a wobble there is "more than twice the best" but not a divergence
    near = [10.0, 4.0, 0.0, 0.5, 1.0, 1.5, 2.0]
    assert not diverging(near, window=4, factor=2.0, floor=0.5)
    assert diverging(near, window=4, factor=2.0, floor=0.0)  # the rule without its floor
    back = [10.0, 4.0, 0.0, 6.0, 7.0, 8.0, 9.0]  # back above half the first error, growing
    assert diverging(back, window=4, factor=2.0, floor=0.5)
    assert not diverging(back, window=4, factor=2.0, floor=0.95)

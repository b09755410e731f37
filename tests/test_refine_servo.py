"""Issue 11 end to end: the refinement stage inside the servo loop ends closer than the coarse
pairs (dense-sift, built-in poster, a CI-sized pose set near the goal)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vitvs_cli.config import ServoConfig
from vitvs_cli.geometry import make_T
from vitvs_cli.sim.scene import SceneConfig
from vitvs_cli.sim.servo_run import World, run_one

#: Start offsets from the goal (camera frame): translation (m), rotation vector direction, deg.
OFFSETS = [
    ((0.02, -0.015, 0.01), (0.6, -0.8, 0.0), 3.0),
    ((-0.015, 0.02, -0.01), (-0.3, 0.4, 0.87), 4.0),
]


def _start(T_goal, t, axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return T_goal @ make_T(Rotation.from_rotvec(np.deg2rad(deg) * axis).as_matrix(), np.array(t))


@pytest.fixture(scope="module")
def runs():
    """{mode: [ServoRunRecord per offset]}: 224 px input and gain 0.3 keep it to a few seconds."""
    scene = SceneConfig()
    out = {}
    for mode in ("none", "local"):
        cfg = ServoConfig(
            backbone="dense-sift",
            rotation_compensation=False,
            input_size=224,
            gain=0.3,
            max_iterations=40,
            protocol="strict",  # short CI-sized runs (authors allows no stop before 300)
            refine=mode,
        )
        world = World(scene, cfg)
        out[mode] = [
            run_one(world, i, _start(world.T_goal, *o)).record for i, o in enumerate(OFFSETS)
        ]
    return out


def test_refined_runs_end_closer_than_coarse_ones(runs):
    for coarse, fine in zip(runs["none"], runs["local"], strict=True):
        assert coarse.initial_error_m == fine.initial_error_m > 0.02
        # the coarse pairs stall on the patch grid (millimetres off); refined ones go on
        assert fine.end_error_mm < 0.2 * coarse.end_error_mm, (coarse, fine)
        assert fine.end_error_mm < 1.0 and fine.end_error_deg < 0.1


def test_refine_stage_time_is_reported_per_iteration(runs):
    for rec in runs["local"]:
        ms = rec.time_per_iteration_ms
        assert ms["refine"] > 0 and ms["refine_track"] <= ms["refine"]
    for rec in runs["none"]:
        assert not any(k.startswith("refine") for k in rec.time_per_iteration_ms)


def test_records_tally_the_hand_over_per_step(runs):
    for rec in runs["local"]:
        tally = rec.refine
        assert sum(tally["steps"].values()) == rec.iterations
        assert tally["steps"].get("refined", 0) > 0 and 0.0 < tally["refined_fraction"] <= 1.0
        assert tally["last"] in tally["steps"] and tally["first_refined"] is not None
        assert "refine" in rec.to_dict()
    for rec in runs["none"]:  # the paper's method: no tally, the line unchanged
        assert rec.refine is None and "refine" not in rec.to_dict()

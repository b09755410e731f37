import numpy as np
import pytest

from vitvs_cli.camera import Intrinsics
from vitvs_cli.errors import ConfigError
from vitvs_cli.ibvs import (
    EmaFilter,
    IbvsConfig,
    clamp_twist,
    control_law,
    ibvs_step,
    interaction_matrix,
    sample_depth,
)


def test_interaction_matrix_hand_values():
    L = interaction_matrix(np.array([[0.1, -0.2]]), np.array([2.0]))
    # x = 0.1, y = -0.2, Z = 2
    want = np.array(
        [
            [-0.5, 0.0, 0.05, -0.02, -1.01, -0.2],
            [0.0, -0.5, -0.1, 1.04, 0.02, -0.1],
        ]
    )
    np.testing.assert_allclose(L, want, atol=1e-12)


def test_interaction_matrix_predicts_point_motion():
    # Finite differences: move the camera by a small twist and compare the image motion.
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(-0.3, 0.3, (5, 2)), rng.uniform(0.5, 1.5, 5)])
    v = np.array([0.01, -0.02, 0.015, 0.02, -0.01, 0.03])
    dt = 1e-4
    R = Rotation.from_rotvec(v[3:] * dt).as_matrix()
    P2 = (P - v[:3] * dt) @ R  # point coordinates in the moved camera: R^T (P - t)
    s1, s2 = P[:, :2] / P[:, 2:], P2[:, :2] / P2[:, 2:]
    L = interaction_matrix(s1, P[:, 2])
    np.testing.assert_allclose((s2 - s1).reshape(-1) / dt, L @ v, rtol=1e-3, atol=1e-6)


def test_one_step_moves_points_toward_targets():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(1)
    P = np.column_stack([rng.uniform(-0.3, 0.3, (8, 2)), rng.uniform(0.8, 1.2, 8)])
    desired = P[:, :2] / P[:, 2:]
    # current camera displaced: points seen from a shifted, slightly rotated pose
    R = Rotation.from_rotvec([0.02, -0.03, 0.1]).as_matrix()
    Pc = (P - np.array([0.05, -0.04, 0.1])) @ R
    cur = Pc[:, :2] / Pc[:, 2:]
    v, e = control_law(cur, desired, Pc[:, 2], gain=0.5)
    dt = 0.2
    Rm = Rotation.from_rotvec(v[3:] * dt).as_matrix()
    Pn = (Pc - v[:3] * dt) @ Rm
    nxt = Pn[:, :2] / Pn[:, 2:]
    assert np.linalg.norm(nxt - desired) < 0.95 * np.linalg.norm(cur - desired)


def test_ema_filter_and_reset():
    f = EmaFilter(0.8)
    v = np.ones(6)
    np.testing.assert_allclose(f(v), 0.8)
    np.testing.assert_allclose(f(v), 0.8 + 0.2 * 0.8)
    f.reset()
    np.testing.assert_allclose(f(2 * v), 1.6)


def test_clamp_keeps_direction():
    v = np.array([2.0, -1.0, 0, 0, 0, 0.5])
    c = clamp_twist(v, 1.0)
    assert np.max(np.abs(c)) == pytest.approx(1.0)
    np.testing.assert_allclose(c / np.linalg.norm(c), v / np.linalg.norm(v))
    np.testing.assert_array_equal(clamp_twist(v * 0.1, 1.0), v * 0.1)


def test_unknown_depth_points_are_dropped_and_too_few_is_typed():
    K = Intrinsics(100, 100, 10, 10, 21, 21)
    depth = np.ones((21, 21))
    depth[5, 5] = 0.0
    depth[6, 6] = np.nan
    d = np.array([[5, 5], [6, 6], [10, 10], [15, 15]], float)
    c = d + 1.0
    c[:2] = d[:2]  # the two unknown-depth points stay where depth is unknown
    r = ibvs_step(d, c, depth, K, IbvsConfig())
    assert r.used.tolist() == [False, False, True, True]
    assert not r.ok and r.status == "unknown_depth"  # 4 pairs, 2 with depth: depth's fault
    np.testing.assert_array_equal(r.twist, 0)
    r3 = ibvs_step(d[2:], c[2:], np.ones((21, 21)), K, IbvsConfig())
    assert not r3.ok and r3.status == "not_enough_features"  # 2 pairs: too few to begin with
    r2 = ibvs_step(d[2:].tolist() * 2, (c[2:]).tolist() * 2, depth, K, IbvsConfig())
    assert r2.ok and r2.n_used == 4 and r2.error.shape == (8,)


def test_sample_depth_outside_is_nan():
    z = sample_depth(np.ones((4, 4)), np.array([[-1, 0], [1.4, 2.6], [4, 0]]))
    assert np.isnan(z[0]) and z[1] == 1 and np.isnan(z[2])


def test_config_validation():
    with pytest.raises(ConfigError, match="alpha must be in"):
        IbvsConfig(alpha=0)
    with pytest.raises(ConfigError, match="gain"):
        IbvsConfig(gain=-1)


def test_ema_start_first_begins_at_the_first_twist():
    v1, v2 = np.arange(6.0), np.ones(6)
    f = EmaFilter(0.8, start="first")
    np.testing.assert_array_equal(f(v1), v1)
    np.testing.assert_allclose(f(v2), 0.8 * v2 + 0.2 * v1)
    f.reset()
    np.testing.assert_array_equal(f(v2), v2)
    z = EmaFilter(0.8)  # default unchanged: from zero
    np.testing.assert_allclose(z(v1), 0.8 * v1)
    with pytest.raises(ConfigError, match="EMA start"):
        EmaFilter(0.8, start="one")


def _authors_like(desired, current, depth, K, gain):
    """The authors' ibvs() literally: round, depth at int pixel (0/outside -> 100 m), pinv."""
    s_star, s = np.round(desired).astype(int), np.round(current).astype(int)
    h, w = depth.shape
    Z = []
    for u, v in s:
        Z.append(depth[v, u] if (0 <= u < w and 0 <= v < h and depth[v, u] != 0) else 100.0)
    xy = np.column_stack([(s[:, 0] - K.cx) / K.fx, (s[:, 1] - K.cy) / K.fy])
    xy_star = np.column_stack([(s_star[:, 0] - K.cx) / K.fx, (s_star[:, 1] - K.cy) / K.fy])
    e = (xy - xy_star).reshape(-1, 1)
    L = np.zeros((2 * len(xy), 6))
    for i, ((x, y), z) in enumerate(zip(xy, Z, strict=True)):
        L[2 * i] = [-1 / z, 0, x / z, x * y, -(1 + x**2), y]
        L[2 * i + 1] = [0, -1 / z, y / z, 1 + y**2, -x * y, -x]
    return (-gain * np.linalg.pinv(L) @ e).ravel()


def test_rounding_and_unknown_depth_options_follow_the_authors():
    K = Intrinsics(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=640, height=480)
    rng = np.random.default_rng(4)
    desired = rng.uniform([0, 0], [640, 480], (12, 2))
    current = desired + rng.normal(0, 6, (12, 2))
    current[0] = (700.3, 20.2)  # outside the image
    depth = np.full((480, 640), 0.6, np.float32) + rng.uniform(0, 0.1, (480, 640)).astype(
        np.float32
    )
    depth[np.round(current[1, 1]).astype(int), np.round(current[1, 0]).astype(int)] = 0.0
    cfg = IbvsConfig(round_pixels=True, unknown_depth_m=100.0)
    res = ibvs_step(desired, current, depth, K, cfg)
    assert res.ok and res.n_used == 12
    np.testing.assert_allclose(
        res.raw_twist, _authors_like(desired, current, depth, K, 0.03), rtol=1e-5, atol=1e-12
    )  # (1/Z then x, versus x / Z: the 100 m points make L ill-conditioned)
    unrounded = ibvs_step(desired, current, depth, K, IbvsConfig(unknown_depth_m=100.0))
    assert unrounded.n_used == 12
    assert np.max(np.abs(unrounded.raw_twist / res.raw_twist - 1)) > 1e-3
    plain = ibvs_step(desired, current, depth, K, IbvsConfig())  # defaults: drop, no rounding
    assert plain.n_used == 10
    assert not np.allclose(plain.raw_twist, res.raw_twist)
    with pytest.raises(ConfigError, match="unknown_depth_m"):
        IbvsConfig(unknown_depth_m=0.0)

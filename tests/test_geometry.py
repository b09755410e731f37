import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from vitvs_cli.errors import ShapeError
from vitvs_cli.geometry import (
    adjoint,
    apply_camera_twist,
    closest_roll_deg,
    interpolate,
    invert,
    make_T,
    pose_error,
    roll,
    rotation_angle,
    se3_exp,
    se3_log,
    wrap_deg,
)


def twist_matrix(xi: np.ndarray) -> np.ndarray:
    """4x4 element of se(3) for xi = (v, w), for checking against scipy's expm."""
    v, w = xi[:3], xi[3:]
    X = np.zeros((4, 4))
    X[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
    X[:3, 3] = v
    return X


def random_pose(rng: np.random.Generator) -> np.ndarray:
    return make_T(Rotation.random(random_state=rng).as_matrix(), rng.normal(size=3))


def test_exp_pure_rotation():
    T = se3_exp(np.array([0, 0, 0, 0, 0, np.pi / 2]))
    np.testing.assert_allclose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], 0.0, atol=1e-15)
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])


def test_exp_pure_translation():
    T = se3_exp(np.array([1.0, -2.0, 3.0, 0, 0, 0]))
    np.testing.assert_array_equal(T[:3, :3], np.eye(3))
    np.testing.assert_array_equal(T[:3, 3], [1.0, -2.0, 3.0])


def test_exp_screw_known_answer():
    # Half a turn about z while moving 1 m along x: the origin ends at (0, 2/pi, 0).
    T = se3_exp(np.array([1.0, 0, 0, 0, 0, np.pi]))
    np.testing.assert_allclose(T[:3, 3], [0.0, 2.0 / np.pi, 0.0], atol=1e-15)
    np.testing.assert_allclose(T[:3, :3], np.diag([-1.0, -1.0, 1.0]), atol=1e-15)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-8, 1e-4, 0.99e-2, 1.01e-2, 0.1, 0.5, 2.0, 3.1])
def test_exp_matches_matrix_exponential(angle):
    rng = np.random.default_rng(7)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    xi = np.concatenate([rng.normal(size=3), angle * axis])
    np.testing.assert_allclose(se3_exp(xi), expm(twist_matrix(xi)), rtol=0, atol=1e-13)


@pytest.mark.parametrize("angle", [0.0, 1e-10, 1e-6, 1e-4, 0.99e-2, 1.01e-2, 0.3, 1.5, 3.0])
def test_log_of_exp_is_identity(angle):
    rng = np.random.default_rng(3)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    xi = np.concatenate([rng.normal(size=3), angle * axis])
    np.testing.assert_allclose(se3_log(se3_exp(xi)), xi, rtol=0, atol=1e-12)


def test_exp_of_log_random_poses():
    rng = np.random.default_rng(11)
    for _ in range(20):
        T = random_pose(rng)
        np.testing.assert_allclose(se3_exp(se3_log(T)), T, atol=1e-12)


def test_small_angle_is_first_order():
    xi = np.array([0.1, 0.2, -0.3, 1e-7, -2e-7, 3e-7])
    T = se3_exp(xi)
    # To first order exp(xi) = I + hat(xi); the error is O(|xi|^2).
    np.testing.assert_allclose(T, np.eye(4) + twist_matrix(xi), atol=1e-6)
    np.testing.assert_allclose(se3_log(T), xi, atol=1e-15)


def test_invert():
    rng = np.random.default_rng(0)
    T = random_pose(rng)
    np.testing.assert_allclose(T @ invert(T), np.eye(4), atol=1e-14)
    np.testing.assert_allclose(invert(invert(T)), T, atol=1e-14)


def test_make_T_layout():
    R = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    T = make_T(R, [1, 2, 3])
    np.testing.assert_array_equal(T[:3, :3], R)
    np.testing.assert_array_equal(T[:3, 3], [1, 2, 3])
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])


def test_pose_error_known_answer():
    Ta = make_T(np.eye(3), [1.0, 1.0, 1.0])
    Tb = make_T(Rotation.from_rotvec([0.3, 0, 0]).as_matrix(), [4.0, 5.0, 1.0])
    t, r = pose_error(Ta, Tb)
    assert isinstance(t, float) and isinstance(r, float)
    assert t == pytest.approx(5.0, abs=1e-15)
    assert r == pytest.approx(0.3, abs=1e-15)


def test_pose_error_rotation_is_relative():
    # Same relative rotation composed onto any common rotation gives the same angle.
    rng = np.random.default_rng(5)
    Rc = Rotation.random(random_state=rng).as_matrix()
    Rrel = Rotation.from_rotvec([0, 0.2, 0.4]).as_matrix()
    _, r = pose_error(make_T(Rc, np.zeros(3)), make_T(Rc @ Rrel, np.zeros(3)))
    assert r == pytest.approx(np.hypot(0.2, 0.4), abs=1e-14)


def test_pose_error_batched_and_broadcast():
    rng = np.random.default_rng(2)
    A = np.stack([random_pose(rng) for _ in range(5)])
    B = np.stack([random_pose(rng) for _ in range(5)])
    t, r = pose_error(A, B)
    assert t.shape == (5,) and r.shape == (5,)
    for i in range(5):
        ti, ri = pose_error(A[i], B[i])
        assert t[i] == pytest.approx(ti) and r[i] == pytest.approx(ri)
    t1, r1 = pose_error(A[0], B)
    assert t1.shape == (5,) and r1[0] == pytest.approx(pose_error(A[0], B[0])[1])
    with pytest.raises(ShapeError, match=r"\(5, 4, 4\) and \(3, 4, 4\)"):
        pose_error(A, B[:3])


def test_rotation_angle_half_turn():
    assert rotation_angle(np.diag([1.0, -1.0, -1.0])) == pytest.approx(np.pi)


def test_interpolate_endpoints_and_midpoint():
    T0 = make_T(np.eye(3), [0.0, 0.0, 1.0])
    T1 = make_T(Rotation.from_rotvec([0, 0, 1.2]).as_matrix(), [2.0, 0.0, 1.0])
    np.testing.assert_allclose(interpolate(T0, T1, 0.0), T0, atol=1e-15)
    np.testing.assert_allclose(interpolate(T0, T1, 1.0), T1, atol=1e-15)
    Tm = interpolate(T0, T1, 0.5)
    np.testing.assert_allclose(Tm[:3, 3], [1.0, 0.0, 1.0])
    np.testing.assert_allclose(Tm[:3, :3], Rotation.from_rotvec([0, 0, 0.6]).as_matrix())
    stack = interpolate(T0, T1, np.array([0.0, 0.25, 1.0]))
    assert stack.shape == (3, 4, 4)
    np.testing.assert_allclose(stack[1], interpolate(T0, T1, 0.25))


def test_interpolate_from_a_rotated_start():
    rng = np.random.default_rng(9)
    T0, T1 = random_pose(rng), random_pose(rng)
    _, full = pose_error(T0, T1)
    _, part = pose_error(T0, interpolate(T0, T1, 0.3))
    assert part == pytest.approx(0.3 * full, abs=1e-12)


def test_apply_camera_twist_is_in_the_camera_frame():
    # A camera looking straight down (z_cam = world -z, x_cam = world -y).
    T = make_T(np.array([[0.0, -1, 0], [-1, 0, 0], [0, 0, -1]]), [0.0, 0.0, 0.61])
    T2 = apply_camera_twist(T, np.array([0, 0, 0.5, 0, 0, 0]), 0.2)  # forward 0.1 m
    np.testing.assert_allclose(T2[:3, 3], [0.0, 0.0, 0.51], atol=1e-15)
    T3 = apply_camera_twist(T, np.array([1.0, 0, 0, 0, 0, 0]), 0.1)  # right 0.1 m
    np.testing.assert_allclose(T3[:3, 3], [0.0, -0.1, 0.61], atol=1e-15)
    T4 = apply_camera_twist(T, np.array([0, 0, 0, 0, 0, 1.0]), np.pi / 2)  # about the axis
    np.testing.assert_allclose(T4[:3, 3], T[:3, 3])
    np.testing.assert_allclose(T4[:3, 2], T[:3, 2], atol=1e-15)
    np.testing.assert_allclose(T4[:3, 0], T[:3, 1], atol=1e-15)  # new x = old y


@pytest.mark.parametrize(
    "call, shape",
    [
        (lambda: se3_exp(np.zeros(5)), r"\(5,\)"),
        (lambda: se3_exp(np.zeros((1, 6))), r"\(1, 6\)"),
        (lambda: se3_log(np.eye(3)), r"\(3, 3\)"),
        (lambda: invert(np.eye(4)[:3]), r"\(3, 4\)"),
        (lambda: make_T(np.eye(3), np.zeros(4)), r"\(4,\)"),
        (lambda: make_T(np.eye(2), np.zeros(3)), r"\(2, 2\)"),
        (lambda: pose_error(np.eye(4), np.eye(3)), r"\(3, 3\)"),
        (lambda: interpolate(np.eye(4), np.eye(4), np.zeros((2, 2))), r"\(2, 2\)"),
        (lambda: apply_camera_twist(np.eye(4), np.zeros(3), 0.1), r"\(3,\)"),
    ],
)
def test_shape_errors_name_the_shape(call, shape):
    with pytest.raises(ShapeError, match=shape):
        call()


def test_roll_turns_about_the_optical_axis():
    from vitvs_cli.geometry import roll

    R = roll(90.0)[:3, :3]
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(R @ [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(roll(30.0) @ roll(-30.0), np.eye(4), atol=1e-15)


def _tilt(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    R = np.array([[1.0, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    return make_T(R, np.zeros(3))


@pytest.mark.parametrize("a", [0.0, 37.0, 90.0, -120.0, 179.0])
def test_closest_roll_undoes_a_roll(a):
    T_goal = make_T(
        Rotation.from_euler("xyz", [180.0, 0.0, 30.0], degrees=True).as_matrix(), [0.1, 0.2, 0.6]
    )
    # a camera rolled by -a from the goal needs the roll +a back
    assert closest_roll_deg(T_goal @ roll(-a), T_goal) == pytest.approx(a, abs=1e-9)
    # a tilt about the camera's x axis does not change the roll it needs
    T = T_goal @ _tilt(12.0) @ roll(-a)
    assert closest_roll_deg(T, T_goal) == pytest.approx(a, abs=0.5)


def test_wrap_deg_is_half_open():
    assert wrap_deg(270.0) == -90.0
    assert wrap_deg(180.0) == -180.0 and wrap_deg(-180.0) == -180.0
    assert wrap_deg(-450.0) == -90.0 and wrap_deg(45.5) == 45.5


def test_adjoint_carries_a_body_twist_into_another_frame():
    """The same rigid motion seen from frame a: T_a_b exp(xi_b) T_a_b^-1 = exp(Ad(T_a_b) xi_b)."""
    rng = np.random.default_rng(3)
    T_a_b = make_T(Rotation.random(random_state=4).as_matrix(), rng.normal(size=3))
    xi_b = rng.normal(size=6) * 0.3
    moved = T_a_b @ expm(twist_matrix(xi_b)) @ invert(T_a_b)
    np.testing.assert_allclose(expm(twist_matrix(adjoint(T_a_b) @ xi_b)), moved, atol=1e-10)
    with pytest.raises(ShapeError, match="adjoint"):
        adjoint(np.eye(3))

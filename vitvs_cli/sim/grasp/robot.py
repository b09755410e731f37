"""The Franka Panda with an eye-in-hand camera: camera twists to joint velocities.

    camera twist V_c (camera frame, (v, w))
      -> hand twist V_h = Ad(T_hand_cam) V_c              (camera-to-hand adjoint)
      -> world-aligned twist at the hand origin: (R_world_hand v_h, R_world_hand w_h)
      -> joint velocities by damped least squares on pybullet's geometric Jacobian
         qdot = J^T (J J^T + d^2 I)^-1 V, joints that would leave their limits (minus a margin)
         dropped and the rest re-solved, a null-space pull toward the rest posture added, and
         the whole vector scaled down to the joint velocity limits (direction kept)

Arm joints are velocity-controlled (the target velocity plus a small correction toward the
integrated reference so the arm does not sag); the two fingers are position-controlled. The
command is re-solved at every physics step, so a twist held for one control period moves the
camera by exp(V * period) up to the arm's dynamics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ...geometry import adjoint, invert, make_T

ARM = tuple(range(7))
FINGERS = (9, 10)
HAND = 8  # panda_hand
TCP = 11  # panda_grasptarget: between the fingertips, 10.5 cm along the hand's z
#: The fingertips' depth along the hand's z (panda_grasptarget) above the finger joints' origin
#: (panda_finger_joint1/2 at 5.84 cm): the finger link frames move along hand y only.
_TIP_BELOW_FINGER_JOINT_M = 0.105 - 0.0584
FINGER_OPEN_M = 0.04  # per finger: 8 cm between the fingers
_ARM_FORCES = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
_HOLD_GAIN = 20.0  # 1/s, pull of the commanded velocity toward the integrated reference
_NULL_GAIN = 0.5  # 1/s, null-space pull toward the rest posture


def dls(J: np.ndarray, V: np.ndarray, damping: float) -> np.ndarray:
    """Damped least squares J^T (J J^T + d^2 I)^-1 V."""
    JJt = J @ J.T + (damping**2) * np.eye(J.shape[0])
    return J.T @ np.linalg.solve(JJt, V)


def joint_velocities(
    J: np.ndarray,
    V: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    vmax: np.ndarray,
    dt: float,
    damping: float,
    margin: float,
    q_rest: np.ndarray | None = None,
) -> np.ndarray:
    """qdot (n,) realising the world-aligned twist V (6,) with Jacobian J (6, n), in limits.

    A joint whose next position q + qdot dt would pass lower + margin or upper - margin while
    moving toward that limit is frozen and the others re-solved (at most n passes).
    """
    n = J.shape[1]
    active = np.ones(n, bool)
    qdot = np.zeros(n)
    for _ in range(n):
        Ja = J * active
        qdot = dls(Ja, V, damping)
        if q_rest is not None:
            null = np.eye(n) - np.linalg.pinv(Ja) @ Ja
            qdot = qdot + (null @ (_NULL_GAIN * (q_rest - q))) * active
        nxt = q + qdot * dt
        bad = active & (
            ((nxt > upper - margin) & (qdot > 0)) | ((nxt < lower + margin) & (qdot < 0))
        )
        if not bad.any():
            break
        active &= ~bad
    qdot = qdot * active
    scale = float(np.max(np.abs(qdot) / vmax))
    return qdot / scale if scale > 1.0 else qdot


def pose_twist(T_world_a: np.ndarray, T_world_goal: np.ndarray) -> np.ndarray:  # noqa: N803
    """World-aligned (translation, rotation vector) from frame a to the goal (6,)."""
    dp = T_world_goal[:3, 3] - T_world_a[:3, 3]
    rv = Rotation.from_matrix(T_world_goal[:3, :3] @ T_world_a[:3, :3].T).as_rotvec()
    return np.concatenate([dp, rv])


def ik_iterate(
    pose,
    jacobian,
    set_q,
    T_world_target: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    margin: float,
    q_rest: np.ndarray,
    iterations: int,
) -> np.ndarray:
    """Kinematic IK by damped-least-squares steps inside the joint limits, from q (7,).

    pose() -> T_world_link of the arm as set; jacobian(q) -> (6, 7); set_q(q) teleports the arm.
    Stops when the pose error is below 1e-5 (m and rad) or after `iterations`; returns q, the
    arm left at it.
    """
    for _ in range(iterations):
        err = pose_twist(pose(), T_world_target)
        if np.linalg.norm(err[:3]) < 1e-5 and np.linalg.norm(err[3:]) < 1e-5:
            break
        step = joint_velocities(
            jacobian(q), err, q, lower, upper, np.full(7, 0.5), 1.0, 0.02, margin, q_rest
        )
        q = np.clip(q + step, lower, upper)
        set_q(q)
    return q


class Panda:
    """pybullet's franka_panda/panda.urdf with fixed base, driven by velocity commands."""

    def __init__(self, p, client: int, T_world_base: np.ndarray, robot_cfg: dict, T_hand_cam):
        self.p, self.client = p, client
        self.cfg = robot_cfg
        self.T_hand_cam = np.asarray(T_hand_cam, float)
        pos, orn = _pose_to_pb(T_world_base)
        self.uid = p.loadURDF(
            "franka_panda/panda.urdf", pos, orn, useFixedBase=True, physicsClientId=client
        )
        info = [p.getJointInfo(self.uid, j, physicsClientId=client) for j in ARM]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])
        self.vmax = np.array([i[11] for i in info])
        self.q_rest = np.array(robot_cfg["rest_joints_rad"], float)
        for f in FINGERS:
            p.changeDynamics(
                self.uid,
                f,
                lateralFriction=robot_cfg["finger_friction"],
                spinningFriction=0.01,
                physicsClientId=client,
            )
        self._q_ref = self.q()
        self._finger_target = FINGER_OPEN_M

    # state ------------------------------------------------------------------------------
    def set_base(self, T_world_base: np.ndarray) -> None:
        """Put panda_link0's URDF frame at T_world_base (pybullet's base pose is link0's
        inertial frame, 5 cm above it: placing that at T_world_base sank the arm 5 cm)."""
        _set_base(self.p, self.client, self.uid, T_world_base)

    def base_pose(self) -> np.ndarray:
        """T_world_base of panda_link0's URDF frame."""
        return _base_pose(self.p, self.client, self.uid)

    def reset(self, q_arm, finger_opening: float = FINGER_OPEN_M) -> None:
        """Teleport the arm to q_arm (7,) at rest, fingers at `finger_opening` each."""
        p = self.p
        for j, qj in zip(ARM, q_arm, strict=True):
            p.resetJointState(self.uid, j, float(qj), 0.0, physicsClientId=self.client)
        for f in FINGERS:
            p.resetJointState(self.uid, f, finger_opening, 0.0, physicsClientId=self.client)
        self._q_ref = np.asarray(q_arm, float).copy()
        self._finger_target = finger_opening
        self.command(np.zeros(7))

    def q(self) -> np.ndarray:
        st = self.p.getJointStates(self.uid, ARM, physicsClientId=self.client)
        return np.array([s[0] for s in st])

    def q_all(self) -> list[float]:
        st = self.p.getJointStates(self.uid, ARM + FINGERS, physicsClientId=self.client)
        return [s[0] for s in st]

    def finger_positions(self) -> np.ndarray:
        st = self.p.getJointStates(self.uid, FINGERS, physicsClientId=self.client)
        return np.array([s[0] for s in st])

    def link_pose(self, link: int) -> np.ndarray:
        """T_world_link (4, 4) of the URDF link frame."""
        s = self.p.getLinkState(
            self.uid, link, computeForwardKinematics=True, physicsClientId=self.client
        )
        return _pb_to_pose(s[4], s[5])

    def link_origins(self) -> np.ndarray:
        """(13, 3) world positions of the base and links 0..11 (a skeleton for recordings)."""
        pos, _ = self.p.getBasePositionAndOrientation(self.uid, physicsClientId=self.client)
        pts = [pos]
        for j in range(12):
            s = self.p.getLinkState(
                self.uid, j, computeForwardKinematics=True, physicsClientId=self.client
            )
            pts.append(s[4])
        return np.asarray(pts, float)

    def camera_pose(self) -> np.ndarray:
        return self.link_pose(HAND) @ self.T_hand_cam

    def tcp_pose(self) -> np.ndarray:
        """T_world_tcp (4, 4): the hand's orientation at the midpoint of the two fingertips.

        Each fingertip is its finger link's origin moved 4.66 cm down the hand's z (to the
        depth of panda_grasptarget); with both fingers equally open this is panda_grasptarget
        itself, with uneven fingers (one blocked by the object) it follows them.
        """
        T_hand = self.link_pose(HAND)
        tips = [
            self.link_pose(f)[:3, 3] + T_hand[:3, 2] * _TIP_BELOW_FINGER_JOINT_M for f in FINGERS
        ]
        return make_T(T_hand[:3, :3], 0.5 * (tips[0] + tips[1]))

    def jacobian(self, link: int) -> np.ndarray:
        """(6, 7) geometric Jacobian at the link frame origin: rows (v, w) in world axes."""
        p = self.p
        s = p.getLinkState(
            self.uid, link, computeForwardKinematics=True, physicsClientId=self.client
        )
        T_com = _pb_to_pose(s[0], s[1])
        origin = invert(T_com) @ np.append(s[4], 1.0)
        qa = self.q_all()
        zeros = [0.0] * len(qa)
        lin, ang = p.calculateJacobian(
            self.uid, link, origin[:3].tolist(), qa, zeros, zeros, physicsClientId=self.client
        )
        return np.vstack([np.asarray(lin)[:, :7], np.asarray(ang)[:, :7]])

    # commands ---------------------------------------------------------------------------
    def qdot_for_link_twist(self, link: int, V_world: np.ndarray, dt: float, damping: float):
        """Joint velocities for a world-aligned twist (6,) of `link`'s frame origin."""
        return joint_velocities(
            self.jacobian(link),
            V_world,
            self.q(),
            self.lower,
            self.upper,
            self.vmax,
            dt,
            damping,
            self.cfg["joint_limit_margin_rad"],
            self.q_rest,
        )

    def qdot_for_camera_twist(self, V_cam: np.ndarray, dt: float, damping: float) -> np.ndarray:
        """Joint velocities for a camera twist (6,) in the camera frame (OpenCV axes)."""
        V_hand = adjoint(self.T_hand_cam) @ np.asarray(V_cam, float)
        R = self.link_pose(HAND)[:3, :3]
        V_world = np.concatenate([R @ V_hand[:3], R @ V_hand[3:]])
        return self.qdot_for_link_twist(HAND, V_world, dt, damping)

    def command(self, qdot: np.ndarray, dt: float = 0.0) -> None:
        """Velocity-control the arm at qdot (7,) for the next dt seconds; fingers hold target."""
        qdot = np.asarray(qdot, float)
        cmd = np.clip(qdot + _HOLD_GAIN * (self._q_ref - self.q()), -self.vmax, self.vmax)
        self._q_ref = self._q_ref + qdot * dt
        self.p.setJointMotorControlArray(
            self.uid,
            ARM,
            self.p.VELOCITY_CONTROL,
            targetVelocities=cmd.tolist(),
            forces=list(_ARM_FORCES),
            physicsClientId=self.client,
        )
        self._fingers()

    def hold(self) -> None:
        """Hold the current reference (use after an external reset)."""
        self.command(np.zeros(7))

    def set_fingers(self, opening: float) -> None:
        """Target opening per finger (m, 0..0.04); applied at the next command."""
        self._finger_target = float(np.clip(opening, 0.0, FINGER_OPEN_M))
        self._fingers()

    def _fingers(self) -> None:
        f = self.cfg["finger_force_n"]
        self.p.setJointMotorControlArray(
            self.uid,
            FINGERS,
            self.p.POSITION_CONTROL,
            targetPositions=[self._finger_target] * 2,
            forces=[f, f],
            positionGains=[0.05, 0.05],
            targetVelocities=[0.0, 0.0],
            physicsClientId=self.client,
        )

    def solve_ik(self, T_world_target: np.ndarray, link: int, iterations: int = 300) -> tuple:
        """Kinematic IK from the rest posture by DLS iterations (teleports the arm).

        Returns (q (7,), translation error m, rotation error rad). The arm is left at q.
        """
        self.reset(self.q_rest)

        def set_q(q):
            for j, qj in zip(ARM, q, strict=True):
                self.p.resetJointState(self.uid, j, float(qj), 0.0, physicsClientId=self.client)

        q = ik_iterate(
            lambda: self.link_pose(link),
            lambda q: self.jacobian(link),  # of the arm as set (= q)
            set_q,
            T_world_target,
            self.q_rest.copy(),
            self.lower,
            self.upper,
            self.cfg["joint_limit_margin_rad"],
            self.q_rest,
            iterations,
        )
        err = pose_twist(self.link_pose(link), T_world_target)
        self.reset(q)
        return q, float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))


def half_turn(T_world_grasp: np.ndarray) -> np.ndarray:  # noqa: N803
    """The same parallel-jaw grasp turned half a turn about its approach axis (z)."""
    return np.asarray(T_world_grasp, float) @ np.diag([-1.0, -1.0, 1.0, 1.0])


@dataclass(frozen=True)
class IKSolution:
    """A kinematic inverse-kinematics answer: q (7,), residual translation (m) and rotation
    (rad), the smallest distance of a joint to its limit (rad; negative: outside), and whether
    it counts as reachable (residuals under tolerance and every joint inside its limits)."""

    q: np.ndarray
    error_m: float
    error_rad: float
    limit_margin_rad: float
    reachable: bool


@dataclass(frozen=True)
class GraspChoice:
    """The reachable one of symmetric grasps: index into the candidates (-1: none reachable),
    its pose, and the IK of every candidate's pre-grasp and grasp (in candidate order)."""

    index: int
    T_world_grasp: np.ndarray | None
    pre: tuple[IKSolution, ...]
    grasp: tuple[IKSolution, ...]

    @property
    def arm_limit(self) -> bool:
        return self.index < 0


class PandaKinematics:
    """A kinematic copy of the Panda in a private pybullet client: IK that never touches the
    physics world (a reachability check cannot disturb a trial), joint-limit aware.

    The solve mirrors the arm's Cartesian controller: damped least squares from the seed
    posture, joints frozen at their limits minus the margin, null-space pull to the rest
    posture, so the answer is (close to) the posture the real motion would end in.
    """

    def __init__(self, robot_cfg: dict, data_path: str | None = None):
        from .world import import_pybullet, quiet_stdout

        p, pybullet_data = import_pybullet()
        self.p, self.cfg = p, robot_cfg
        with quiet_stdout():
            self.client = p.connect(p.DIRECT)
        p.setAdditionalSearchPath(
            data_path or pybullet_data.getDataPath(), physicsClientId=self.client
        )
        with quiet_stdout():
            self.uid = p.loadURDF(
                "franka_panda/panda.urdf", useFixedBase=True, physicsClientId=self.client
            )
        info = [p.getJointInfo(self.uid, j, physicsClientId=self.client) for j in ARM]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])
        self.q_rest = np.array(robot_cfg["rest_joints_rad"], float)

    def close(self) -> None:
        if self.client is not None:
            try:
                self.p.disconnect(physicsClientId=self.client)
            except self.p.error:
                pass
        self.client = None

    def _set(self, q: np.ndarray, fingers: float = FINGER_OPEN_M) -> None:
        for j, qj in zip(ARM, q, strict=True):
            self.p.resetJointState(self.uid, j, float(qj), 0.0, physicsClientId=self.client)
        for f in FINGERS:
            self.p.resetJointState(self.uid, f, fingers, 0.0, physicsClientId=self.client)

    def _pose(self, link: int) -> np.ndarray:
        s = self.p.getLinkState(
            self.uid, link, computeForwardKinematics=True, physicsClientId=self.client
        )
        return _pb_to_pose(s[4], s[5])

    def _jacobian(self, link: int, q: np.ndarray) -> np.ndarray:
        p = self.p
        s = p.getLinkState(
            self.uid, link, computeForwardKinematics=True, physicsClientId=self.client
        )
        origin = invert(_pb_to_pose(s[0], s[1])) @ np.append(s[4], 1.0)
        qa = [*map(float, q), FINGER_OPEN_M, FINGER_OPEN_M]
        zeros = [0.0] * len(qa)
        lin, ang = p.calculateJacobian(
            self.uid, link, origin[:3].tolist(), qa, zeros, zeros, physicsClientId=self.client
        )
        return np.vstack([np.asarray(lin)[:, :7], np.asarray(ang)[:, :7]])

    def solve(
        self,
        T_world_base: np.ndarray,  # noqa: N803
        T_world_target: np.ndarray,  # noqa: N803
        link: int,
        q_seed: np.ndarray,
        iterations: int = 300,
        tol_m: float = 1e-3,
        tol_rad: float = 1e-2,
    ) -> IKSolution:
        """IK of `link` to T_world_target with the base at T_world_base, from q_seed (7,)."""
        _set_base(self.p, self.client, self.uid, T_world_base)
        margin = self.cfg["joint_limit_margin_rad"]
        q = np.clip(np.asarray(q_seed, float), self.lower, self.upper)
        self._set(q)
        q = ik_iterate(
            lambda: self._pose(link),
            lambda q: self._jacobian(link, q),
            self._set,
            T_world_target,
            q,
            self.lower,
            self.upper,
            margin,
            self.q_rest,
            iterations,
        )
        err = pose_twist(self._pose(link), T_world_target)
        et, er = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
        m = float(np.min(np.minimum(q - self.lower, self.upper - q)))
        return IKSolution(q, et, er, m, bool(et <= tol_m and er <= tol_rad and m > 0.0))


def choose_reachable_grasp(
    kin: PandaKinematics,
    T_world_base: np.ndarray,  # noqa: N803
    candidates: list[np.ndarray],
    q_now: np.ndarray,
    approach_m: float,
    link: int = TCP,
) -> GraspChoice:
    """Of symmetric grasp poses (e.g. a grasp and its half_turn), the reachable one that
    needs the least joint motion from q_now.

    For each candidate: IK of the pre-grasp (approach_m back along the approach axis) from
    q_now, then of the grasp from that answer; a candidate is reachable when both are (inside
    the joint limits, residuals under 1 mm / 0.6 deg). Ties go to the earlier candidate.
    """
    back = np.eye(4)
    back[2, 3] = -approach_m
    pres, grasps, cost = [], [], []
    for T in candidates:
        pre = kin.solve(T_world_base, np.asarray(T, float) @ back, link, q_now)
        g = kin.solve(T_world_base, T, link, pre.q)
        pres.append(pre)
        grasps.append(g)
        ok = pre.reachable and g.reachable
        cost.append(float(np.abs(g.q - np.asarray(q_now, float)).sum()) if ok else np.inf)
    i = int(np.argmin(cost)) if np.isfinite(min(cost, default=np.inf)) else -1
    Tg = None if i < 0 else np.asarray(candidates[i], float)
    return GraspChoice(i, Tg, tuple(pres), tuple(grasps))


def _T_base_com(p, client: int, uid: int) -> np.ndarray:  # noqa: N802
    d = p.getDynamicsInfo(uid, -1, physicsClientId=client)
    return _pb_to_pose(d[3], d[4])


def _set_base(p, client: int, uid: int, T_world_base: np.ndarray) -> None:  # noqa: N803
    T = np.asarray(T_world_base, float) @ _T_base_com(p, client, uid)
    pos, orn = _pose_to_pb(T)
    p.resetBasePositionAndOrientation(uid, pos, orn, physicsClientId=client)


def _base_pose(p, client: int, uid: int) -> np.ndarray:
    pos, orn = p.getBasePositionAndOrientation(uid, physicsClientId=client)
    return _pb_to_pose(pos, orn) @ invert(_T_base_com(p, client, uid))


def _pose_to_pb(T: np.ndarray) -> tuple[list[float], list[float]]:
    q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x, y, z, w as pybullet wants
    return T[:3, 3].tolist(), q.tolist()


def _pb_to_pose(pos, orn) -> np.ndarray:
    return make_T(Rotation.from_quat(orn).as_matrix(), np.asarray(pos, float))

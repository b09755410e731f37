"""One grasp-sim trial: servo to the desired view of a category, then execute the stored grasp.

Every trial is a pure function of (scene, instance, repeat index, seed): its world is built
fresh by World.reset_for_trial (only its own instance, at the instance's cached rest pose),
so nothing of an earlier trial, another instance or another process reaches it.

Grasping (task "grasp"), per trial:
 1. Desired view (once per category and process): the reference instance at its reference
    place, the camera at the desired pose above it (IK on the kinematic twin); the grasp is
    stored as the gripper pose in that desired camera frame, T_cam_grasp.
 2. world.reset_for_trial: the test instance at the placement drawn for the repeat index
    (world.draw_setup), the robot at the start pose that sees the whole placement area.
 3. Masks (--mask): "depth" (default) segments the depth image (segment.segment_depth: the
    table plane removed, the largest blob above it); "segmentation" uses the simulator's
    perfect masks (an upper bound standing in for SAM); "none" runs without. A depth mask that
    finds no object is empty, so that step has no pairs and counts toward "lost".
 4. Rotation compensation (roll the camera by the chosen angle), then servo: each step renders,
    calls ViTVS.step and holds the twist for control.period_s of simulated time, until it
    settles, is lost (fewer than 3 pairs for lost_window steps), diverges (outcome.diverging
    over lost_window steps) or hits max_iterations. With --rotation-recheck (off by default),
    once the feature error stops falling (rotation.Recheck) the rolls are scored again from
    the current view and a winning turn other than 0 rolls the wrist (recheck_roll);
    rotation["rechecks"] records it, and divergence is judged from the roll on.
 5. Unless lost or diverged: the grasp relative to the converged camera,
    T_world_cmd = T_world_cam @ T_cam_grasp, or its half turn (world.reachable_grasp: the
    reachable one inside the joint limits; neither: arm fault). Approach from approach_m back
    along the approach axis, close, lift by lift_m, hold hold_s. When the fingers close, the
    TCP (fingertip midpoint) is compared with the stored grasp carried over to the instance's
    true pose (position error and approach tilt, outcome.tcp_error), or with the nearest of
    the grasps the category's grasp_symmetry makes equal to it (equivalent_grasps).
 6. outcome.judge: success = settled + within tolerance at the fingertips + lifted by
    success_height_m and held; failure reasons in outcome.FAILURE_REASONS order (lost,
    diverged, not_converged, wrong_rotation, arm_limit, missed, slipped). Table contact is
    logged as information only.
Box lifting (task "box"): the box stands at its reference pose on the base; the robot base is
offset from its nominal pose and the arm starts in the joint configuration of the desired view.

The "ideal" camera pose is the desired camera carried over to the test instance's true pose
(T_world_obj inv(T_world_ref) T_world_cam_desired); end errors are against it.

Trial ids are stable under selection and extension: 1000 x the instance's position in
objects.catalogue() + the repeat index (trial 2003 = the fourth repeat of the third instance),
so a run directory grows by more repeats or instances without renumbering what it holds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ...config import MASK_MODES, GraspConfig
from ...controllers import Observation
from ...errors import ConfigError
from ...geometry import closest_roll_deg, invert, pose_error, roll, wrap_deg
from ...records import GraspTrialRecord, rotation_record
from ...refine import RefineTally
from ...runs import ItemResult, StopRule, item_seed
from .objects import catalogue
from .outcome import (
    FAILURE_REASONS,
    GraspLog,
    Tolerances,
    diverging,
    judge,
    tcp_error,
)
from .robot import HAND, TCP, half_turn
from .scene import MAX_REPEATS, GraspScene, looking_down, planar_pose
from .segment import DepthMaskConfig, segment_depth
from .world import Frame, SimulationError, World, draw_setup, reference_place

__all__ = [
    "FAILURE_REASONS",
    "MASK_MODES",
    "GraspConfig",
    "Session",
    "TrialSpec",
    "run_trial",
    "trial_id",
    "trial_plan",
]

STAGES = ("render", "features", "matching", "control", "physics", "recording")
#: The stage a refine mode adds to STAGES (time_per_iteration_ms has it only with one).
REFINE_STAGE = "refine"
#: The servo is stopped as diverging when its feature error stays above this factor times its
#: best value and above DIVERGE_FLOOR times its first value for control.lost_window steps and
#: grows over them (outcome.diverging).
DIVERGE_FACTOR = 2.0
DIVERGE_FLOOR = 0.5


@dataclass(frozen=True)
class TrialSpec:
    trial: int
    category: str
    instance: str
    index: int  # k-th trial of this instance


def trial_id(instance: str, index: int) -> int:
    """The stable id of the index-th repeat of an instance (module docstring)."""
    names = list(catalogue())
    if instance not in names:
        raise ConfigError(f"unknown object instance {instance!r}")
    if not 0 <= index < MAX_REPEATS:
        raise ConfigError(f"trials per instance: at most {MAX_REPEATS}, got repeat {index}")
    return MAX_REPEATS * names.index(instance) + index


def trial_plan(scene: GraspScene) -> list[TrialSpec]:
    """Every trial of the scene in a fixed order: categories, instances, then repeats; ids
    from trial_id (the same trial keeps its id whatever else is selected)."""
    out = []
    for cat in scene.categories:
        for inst, n in zip(cat.instances, cat.trials, strict=True):
            for k in range(n):
                out.append(TrialSpec(trial_id(inst, k), cat.name, inst, k))
    return out


@dataclass
class DesiredView:
    category: str
    reference: str
    frame: Frame
    mask: np.ndarray | None  # the mask the controller was given (None for --mask none)
    T_world_ref: np.ndarray
    T_world_cam: np.ndarray
    T_cam_grasp: np.ndarray
    q: np.ndarray
    controller: object


def object_mask(mode: str, frame: Frame, uid: int, K, cfg: DepthMaskConfig):
    """The mask of --mask `mode` for one frame: (mask (H, W) bool or None, depth status).
    A depth segmentation that finds nothing gives an all-False mask (no pairs that step)."""
    if mode == "segmentation":
        return frame.mask(uid), "ok"
    if mode == "depth":
        dm = segment_depth(frame.depth, K, cfg)
        return dm.mask, dm.status
    return None, "ok"


class Session:
    """Per-process state: the world, one controller per category (desired view cached)."""

    def __init__(self, scene: GraspScene, cfg: GraspConfig, object_dir=None):
        self.scene, self.cfg = scene, cfg
        self.world = World(scene, cfg.renderer, object_dir, preload=False)
        self.K = scene.intrinsics
        self.depth_cfg = DepthMaskConfig(peel_layer=scene.support is not None)
        self.q_start = None
        if scene.start is not None:
            T = looking_down(scene.start.camera_xyz_m, scene.start.camera_yaw_deg)
            self.q_start = self._ik_camera(T, "start.camera_xyz_m")
        cc = cfg.controller
        backbone = None
        if not cc.is_sparse:
            from ...features import build_backbone

            backbone = build_backbone(
                cc.backbone, cc.input_size, cc.layer, cc.facet, cc.stride, cc.weights, cc.device
            )
        self.backbone = backbone
        self.desired: dict[str, DesiredView] = {}
        from ...controllers import ViTVS

        world = self.world
        for cat in scene.categories:
            place = reference_place(scene, cat.name)
            q = self._ik_camera(
                place @ cat.T_obj_cam_desired(), f"categories.{cat.name}.desired_camera_xyz_m"
            )
            T_ref = world.reset_for_trial(cat.reference, place, scene.T_world_base, q)
            frame = world.render()
            uid = world.objects[cat.reference]
            if not frame.mask(uid).any():
                raise SimulationError(
                    f"categories.{cat.name}: the reference {cat.reference} is not in the "
                    "desired view"
                )
            mask, status = object_mask(cfg.mask, frame, uid, self.K, self.depth_cfg)
            if status != "ok":
                raise SimulationError(
                    f"categories.{cat.name}: --mask depth finds no object in the desired view "
                    f"of {cat.reference} ({status})"
                )
            T_grasp = T_ref @ cat.T_obj_grasp()
            # a view with too few features (AKAZE on the mug at low resolutions) fails its
            # category's trials one by one, recorded, rather than the whole run
            ctrl = ViTVS(
                frame.rgb, self.K, cc, desired_mask=mask, backbone=backbone, require_features=False
            )
            self.desired[cat.name] = DesiredView(
                cat.name,
                cat.reference,
                frame,
                mask,
                T_ref,
                frame.T_world_cam,
                invert(frame.T_world_cam) @ T_grasp,
                q,
                ctrl,
            )

    def _ik_camera(self, T_world_cam: np.ndarray, key: str) -> np.ndarray:
        sc = self.scene
        sol = self.world.kinematics().solve(
            sc.T_world_base, T_world_cam @ invert(sc.T_hand_cam), HAND, sc.robot.rest_joints_rad
        )
        if not sol.reachable:
            raise SimulationError(
                f"{key}: the robot cannot reach this camera pose (IK residual "
                f"{1000 * sol.error_m:.1f} mm, {np.degrees(sol.error_rad):.1f} deg, joint "
                f"limit margin {sol.limit_margin_rad:.3f} rad)"
            )
        return sol.q

    def close(self) -> None:
        self.world.close()

    def describe(self) -> dict:
        d = next(iter(self.desired.values())).controller
        return {
            "renderer": self.world.renderer,
            "renderer_note": self.world.renderer_note,
            **d.describe_config(),
        }


TrialResult = ItemResult


#: Roll speed of the wrist for rotation compensation (rad/s) and the waypoint spacing (deg).
ROLL_SPEED = 0.8
_ROLL_STEP_DEG = 30.0


def roll_camera(world: World, angle_deg: float) -> tuple[float, bool]:
    """Roll the camera by angle_deg about its optical axis, through waypoints.

    The camera's z is the hand's and joint 7's axis, so a roll of a changes q7 by a. Of a and
    a -+ 360 the one that keeps q7 inside its limits is taken (the smaller if both do).
    Returns (the roll executed, whether the last waypoint was reached).
    """
    robot = world.robot
    q7, lo, hi = robot.q()[6], robot.lower[6], robot.upper[6]
    margin = robot.cfg["joint_limit_margin_rad"]
    options = sorted({angle_deg, angle_deg - 360.0 * np.sign(angle_deg)}, key=abs)
    fits = [a for a in options if lo + margin < q7 + np.deg2rad(a) < hi - margin]
    a = (fits or options)[0]
    T0 = robot.camera_pose()
    n = max(1, int(np.ceil(abs(a) / _ROLL_STEP_DEG)))
    speed = world.scene.grasp.speed_mps
    ok = True
    for k in range(1, n + 1):
        ok = world.move_camera_to(
            T0 @ roll(a * k / n),
            speed,
            timeout_s=4.0,
            tol_m=0.003 if k < n else 0.002,
            tol_rad=0.03 if k < n else 0.01,
            angular_speed=ROLL_SPEED,
        )
    return float(a), ok


def recheck_roll(world: World, ctrl, recheck, errs, mask_of, T_ideal, since_roll: int) -> int:
    """The re-check (rotation.Recheck) from the current view: score the candidate rolls as
    the initial compensation does, record it (the ideal roll too), and roll the wrist when
    another turn wins. Returns the step count the divergence test starts from."""
    t0 = time.perf_counter()
    frame = world.render()
    res = ctrl.compensate_rotation(frame.rgb, mask_of(frame))
    ideal = closest_roll_deg(frame.T_world_cam, T_ideal)
    a = recheck.decide(res, errs, ideal_deg=ideal)
    ev = recheck.events[-1]
    ev["error_deg"] = abs(wrap_deg(a - ideal))  # of the roll made (0: none)
    if a != 0.0:
        ev["executed_deg"], ev["reached"] = roll_camera(world, a)
        since_roll = len(errs)
    ev["seconds"] = time.perf_counter() - t0
    return since_roll


def equivalent_grasps(
    T_world_obj: np.ndarray,  # noqa: N803
    T_obj_grasp: np.ndarray,  # noqa: N803
    symmetry: int,
    T_world_tcp: np.ndarray,  # noqa: N803
) -> list[np.ndarray]:
    """The stored grasp on the object's true pose and every grasp its symmetry makes equal:
    turned about the object's vertical axis by 360/n deg steps (symmetry n >= 2), or, for
    symmetry 0 (any turn, e.g. the mug's rim), by the turn that brings it nearest the executed
    TCP; each with its half turn about the approach axis (the gripper is symmetric)."""
    T_obj_tcp = invert(T_world_obj) @ T_world_tcp
    if symmetry == 0:
        p_g, p_t = T_obj_grasp[:3, 3], T_obj_tcp[:3, 3]
        if np.hypot(*p_g[:2]) > 1e-6 and np.hypot(*p_t[:2]) > 1e-6:
            a = np.arctan2(p_t[1], p_t[0]) - np.arctan2(p_g[1], p_g[0])
        else:  # on the axis: the turn that aligns the closing directions
            a = np.arctan2(T_obj_tcp[1, 0], T_obj_tcp[0, 0])
            a -= np.arctan2(T_obj_grasp[1, 0], T_obj_grasp[0, 0])
        turns = [float(np.degrees(a))]
    else:
        turns = [360.0 * k / symmetry for k in range(symmetry)]
    out = []
    for a in turns:
        T = T_world_obj @ planar_pose(0.0, 0.0, a) @ T_obj_grasp
        out += [T, half_turn(T)]
    return out


def at_joint_limit(robot) -> bool:
    """A joint within joint_limit_margin_rad (+ 1 mrad) of its limit."""
    m = robot.cfg["joint_limit_margin_rad"] + 1e-3
    q = robot.q()
    return bool(np.any((q - robot.lower < m) | (robot.upper - q < m)))


def run_trial(session: Session, spec: TrialSpec, recorder=None) -> TrialResult:
    """One trial (see the module docstring): a pure function of the scene, the instance, the
    repeat index and the config seed (the world is rebuilt for it)."""
    sc, cfg, world = session.scene, session.cfg, session.world
    des = session.desired[spec.category]
    cat = sc.category(spec.category)
    ctrl = des.controller
    # Randomness per repeat index, not per trial id: the k-th trial of every instance sees the
    # same placement (or base offset) and pair stream, so instances are compared on equal terms
    # and a trial does not change when other instances are selected or left out.
    ctrl.reset(seed=item_seed(cfg.seed, spec.index))
    wall0 = time.perf_counter()
    s = draw_setup(sc, spec.category, spec.index, cfg.seed)
    q0 = session.q_start if sc.kind == "grasp" and session.q_start is not None else des.q
    T_obj = world.reset_for_trial(spec.instance, s.T_world_place, s.T_world_base, q0)
    robot = world.robot  # new objects after the reset
    uid = world.objects[spec.instance]
    extra = s.drawn
    rest_z = T_obj[2, 3]
    T_ideal = T_obj @ invert(des.T_world_ref) @ des.T_world_cam
    T_start = robot.camera_pose()
    t_init, r_init = pose_error(T_start, T_ideal)

    def mask_of(frame):
        return object_mask(cfg.mask, frame, uid, session.K, session.depth_cfg)[0]

    if recorder is not None:
        recorder.start(des.T_world_cam, T_ideal)
    sim_t = 0.0
    timing = dict.fromkeys(STAGES, 0.0)

    # rotation compensation ----------------------------------------------------------------
    rotation = None
    recheck = None
    poses = [T_start]
    if cfg.rotation_compensation:
        t0 = time.perf_counter()
        frame = world.render()
        res = ctrl.compensate_rotation(frame.rgb, mask_of(frame))
        ideal = closest_roll_deg(T_start, T_ideal)
        error = abs(wrap_deg(res.angle_deg - ideal))
        rotation = rotation_record(res, ideal_deg=ideal, error_deg=error)
        if res.fine is not None:  # the roll left after the fine roll (--rotation-fine)
            rotation["roll_error_deg"] = abs(wrap_deg(res.roll_deg - ideal))
        rotation["seconds"] = time.perf_counter() - t0
        if res.roll_deg != 0.0:
            rotation["executed_deg"], rotation["reached"] = roll_camera(world, res.roll_deg)
        poses.append(robot.camera_pose())
        if cfg.controller.recheck.enabled:
            from ...rotation import Recheck

            recheck = Recheck(cfg.controller.recheck, cfg.controller.rotation, res)

    # servo --------------------------------------------------------------------------------
    ctl = sc.control
    period = ctl.period_s
    twists, errs, npairs, joints = [], [], [], [robot.q()]
    reason = "max_iterations"
    since_roll = 0  # the step count at the last re-check roll
    stop = StopRule(ctl.settle_velocity, ctl.settle_window, ctl.lost_window)
    tally = RefineTally() if cfg.controller.refine_mode != "none" else None
    for it in range(ctl.max_iterations):
        t0 = time.perf_counter()
        frame = world.render()
        m = mask_of(frame)
        obs = Observation(frame.rgb, frame.depth, m, frame.T_world_cam)
        t1 = time.perf_counter()
        step = ctrl.step(obs)
        if tally is not None:
            tally.add(step.refine_status)
        t2 = time.perf_counter()
        if recorder is not None:
            recorder.step(
                it, frame, m, step, robot.link_origins(), world.object_aabb(spec.instance), T_ideal
            )
        t3 = time.perf_counter()
        world.apply_camera_twist(step.twist, period)
        t4 = time.perf_counter()
        sim_t += period
        st = step.timings
        timing["render"] += t1 - t0
        for k in ("features", "matching", "control"):
            timing[k] += st[k]
        if "refine" in st:  # a refine mode's stage (taken out of "matching" by the controller)
            timing[REFINE_STAGE] = timing.get(REFINE_STAGE, 0.0) + st["refine"]
        timing["recording"] += t3 - t2
        timing["physics"] += t4 - t3
        poses.append(robot.camera_pose())
        joints.append(robot.q())
        twists.append(step.twist)
        errs.append(step.error_norm if step.ok else float("nan"))
        npairs.append(len(step.correspondences))
        # after a re-check's roll the error is that of the new pairs: judged from there on
        if diverging(errs[since_roll:], ctl.lost_window, DIVERGE_FACTOR, DIVERGE_FLOOR):
            reason = "diverged"
            break
        why = stop.update(step.ok, step.twist)
        if why is not None:
            reason = why
            break
        if recheck is not None and recheck.due(errs):
            since_roll = recheck_roll(world, ctrl, recheck, errs, mask_of, T_ideal, since_roll)
            poses[-1], joints[-1] = robot.camera_pose(), robot.q()  # after the roll, if any
    if recheck is not None:
        rotation["rechecks"] = recheck.record()
    iters = len(twists)
    T_conv = robot.camera_pose()
    t_end, r_end = pose_error(T_conv, T_ideal)
    offset = (invert(T_ideal) @ T_conv)[:3, 3]  # converged camera in the ideal camera frame
    roll_err = closest_roll_deg(T_conv, T_ideal)

    # grasp --------------------------------------------------------------------------------
    g = sc.grasp
    grasp: dict = {"attempted": False, "choice": None, "arm_fault": False}
    table_contact = False
    touched = 0

    def monitor():
        nonlocal table_contact
        if world.robot_touches(world.table) or (
            world.support is not None and world.robot_touches(world.support)
        ):
            table_contact = True

    lifted, held = 0.0, 0
    tcp_err = tilt = None
    arm_fault = False
    if reason not in ("lost", "diverged"):
        t0 = time.perf_counter()
        T_cmd = T_conv @ des.T_cam_grasp
        ch = world.reachable_grasp([T_cmd, half_turn(T_cmd)], g.approach_m)
        grasp["choice"] = ch.index
        if ch.arm_limit:
            arm_fault = True
        else:
            grasp["attempted"] = True
            T_grasp = ch.T_world_grasp
            back = np.eye(4)
            back[2, 3] = -g.approach_m
            world.open_gripper()
            for key, T, speed, kw in (
                ("pre_reached", T_grasp @ back, g.speed_mps, {}),
                ("reached", T_grasp, 0.5 * g.speed_mps, {"timeout_s": 6.0}),
            ):
                grasp[key] = world.move_gripper_to(T, speed, monitor=monitor, **kw)
                arm_fault |= not grasp[key] and at_joint_limit(robot)
            world.close_gripper(1.0, monitor=monitor)
            touched = world.fingers_touching(spec.instance)
            T_tcp = robot.tcp_pose()
            tcp_err, tilt = min(
                tcp_error(T_tcp, c)
                for c in equivalent_grasps(T_obj, cat.T_obj_grasp(), cat.grasp_symmetry, T_tcp)
            )
            T_lift = robot.link_pose(TCP)
            T_lift[2, 3] += g.lift_m
            grasp["lift_reached"] = world.move_gripper_to(T_lift, g.speed_mps, timeout_s=6.0)
            arm_fault |= not grasp["lift_reached"] and at_joint_limit(robot)
            world.wait(g.hold_s)
            lifted = float(world.object_pose(spec.instance)[2, 3] - rest_z)
            held = world.fingers_touching(spec.instance)
        grasp["seconds"] = time.perf_counter() - t0
    out = judge(
        GraspLog(
            servo_stop=reason,
            roll_error_deg=roll_err,
            grasp_symmetry=cat.grasp_symmetry,
            arm_fault=arm_fault,
            attempted=grasp["attempted"],
            tcp_error_m=tcp_err,
            tilt_deg=tilt,
            fingers_after_close=touched,
            lift_height_m=lifted,
            fingers_after_hold=held,
        ),
        Tolerances(lift_m=g.success_height_m),
    )
    grasp["arm_fault"] = arm_fault
    grasp["roll_error_deg"] = roll_err
    grasp["tcp_error_mm"] = None if tcp_err is None else 1000.0 * tcp_err
    grasp["tilt_deg"] = tilt
    grasp["outcome"] = out.to_dict()
    T_obj_end = world.object_pose(spec.instance)
    world.open_gripper()
    record = GraspTrialRecord(
        trial=spec.trial,
        task=sc.kind,
        category=spec.category,
        instance=spec.instance,
        reference=des.reference,
        same_instance=spec.instance == des.reference,
        repeat=spec.index,
        backbone=cfg.backbone,
        mask=cfg.mask,
        success=out.success,
        failure_reason=out.failure_reason,
        iterations=iters,
        servo_stop_reason=reason,
        initial_error_m=t_init,
        initial_error_deg=float(np.degrees(r_init)),
        end_error_mm=1000.0 * t_end,
        end_error_deg=float(np.degrees(r_end)),
        end_offset_mm=(1000.0 * offset).tolist(),
        rotation=rotation,
        object_start=extra.get("object_start"),
        base_offset=extra.get("base_offset"),
        grasp=grasp,
        lift_height_m=lifted,
        fingers_touching={"after_close": touched, "after_hold": held},
        table_contact=table_contact,
        renderer=world.renderer,
        sim_time_s=sim_t,
        wall_time_s=time.perf_counter() - wall0,
        time_per_iteration_ms={k: 1000.0 * v / max(iters, 1) for k, v in timing.items()},
        refine=None if tally is None else tally.to_dict(),
    )
    arrays = {
        "camera_poses": np.stack(poses),
        "T_world_ideal": T_ideal,
        "twists": np.asarray(twists).reshape(-1, 6),
        "feature_error": np.asarray(errs, float),
        "pairs": np.asarray(npairs, int),
        "joints": np.stack(joints),
        "T_world_obj_start": T_obj,
        "T_world_obj_end": T_obj_end,
    }
    return ItemResult(record, arrays)

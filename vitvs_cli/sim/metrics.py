"""Per-run and per-method metrics of the servoing benchmark.

Per run (from pose sequences T_world_cam (N+1, 4, 4), iteration 0 = start pose):
    end error      final translation (mm) and rotation (deg) error to the desired pose
    APE            mean over iterations of the distance to a reference trajectory at the same
                   iteration: translation (cm) and rotation (deg). Reference "pbvs": the ideal
                   PBVS run from the same start (after its end, its last pose); "line": the
                   straight segment start -> goal (closest point; rotation compared with the
                   slerp at that point's fraction of the segment).
    length ratio   camera path length / reference (PBVS) path length
The authors' ruler (reference "authors", the default under --protocol authors): their
evaluation scripts (catkin_ws/ibvs/src/eval/eval_ape_calc.py, eval_lenght_ratio.py) read the
camera poses recorded after each control step (their history starts after the first step) and
    APE            pose i of N against the point i / (N - 1) of the way along the straight line
                   from the first recorded position to the goal (np.linspace(0, 1, N): the
                   line is walked in as many steps as the run took), the orientation against
                   the normalised linear interpolation of the quaternions (shortest way)
    length ratio   path length over the recorded poses / straight distance from the first
                   recorded position to the goal
Per method: convergence rate over all runs; everything else mean +- std over converged runs.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..geometry import pose_error, rotation_angle
from ..summary import format_table, summarize  # noqa: F401 - re-exported for the simulators


def path_length(poses: np.ndarray) -> float:
    """Sum of camera-centre steps, metres."""
    p = poses[:, :3, 3]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def _rot_angles(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angles (rad) of Ra_i^T Rb_i for stacks (N, 3, 3)."""
    return rotation_angle(np.einsum("nji,njk->nik", Ra, Rb))


def ape_pbvs(poses: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """(translation m, rotation rad) mean distance to the reference at the same iteration."""
    n = len(poses)
    idx = np.minimum(np.arange(n), len(reference) - 1)
    ref = reference[idx]
    dt = np.linalg.norm(poses[:, :3, 3] - ref[:, :3, 3], axis=1)
    dr = _rot_angles(poses[:, :3, :3], ref[:, :3, :3])
    return float(dt.mean()), float(dr.mean())


def ape_line(poses: np.ndarray, T_goal: np.ndarray) -> tuple[float, float]:
    """(translation m, rotation rad) mean distance to the straight segment start -> goal."""
    p0, p1 = poses[0, :3, 3], T_goal[:3, 3]
    seg = p1 - p0
    L2 = float(seg @ seg)
    p = poses[:, :3, 3]
    s = np.zeros(len(p)) if L2 == 0 else np.clip((p - p0) @ seg / L2, 0.0, 1.0)
    dt = np.linalg.norm(p - (p0 + s[:, None] * seg), axis=1)
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([poses[0, :3, :3], T_goal[:3, :3]])))
    dr = _rot_angles(poses[:, :3, :3], slerp(s).as_matrix())
    return float(dt.mean()), float(dr.mean())


def _nlerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Normalised linear interpolation of unit quaternions (N,) -> (N, 4), the shorter way."""
    if q0 @ q1 < 0:
        q1 = -q1
    q = (1.0 - t)[:, None] * q0 + t[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def authors_ruler(recorded: np.ndarray, T_goal: np.ndarray) -> tuple[float, float, float]:
    """(APE translation m, APE rotation rad, length ratio) as the authors' eval scripts compute
    them (module docstring) from `recorded` (N, 4, 4): the poses after each control step.
    NaN for all three without a recorded pose (and the ratio where the first pose is the goal).
    """
    n = len(recorded)
    if n == 0:
        return float("nan"), float("nan"), float("nan")
    t = np.linspace(0.0, 1.0, n)
    p = recorded[:, :3, 3]
    line = (1.0 - t)[:, None] * p[0] + t[:, None] * T_goal[:3, 3]
    dt = np.linalg.norm(p - line, axis=1)
    q = Rotation.from_matrix(np.stack([recorded[0, :3, :3], T_goal[:3, :3]])).as_quat()
    ref = Rotation.from_quat(_nlerp(q[0], q[1], t)).as_matrix()
    dr = _rot_angles(recorded[:, :3, :3], ref)
    straight = float(np.linalg.norm(T_goal[:3, 3] - p[0]))
    ratio = path_length(recorded) / straight if straight > 0 else float("nan")
    return float(dt.mean()), float(dr.mean()), ratio


def run_metrics(
    poses: np.ndarray,
    T_goal: np.ndarray,
    reference: np.ndarray | None,
    ape_reference: str = "pbvs",
    skip: int = 0,
) -> dict:
    """Metrics of one run. poses (N+1, 4, 4) from the sampled start; reference: PBVS poses.

    skip: leading poses left out of APE (the rolled start of rotation compensation sits at
    index 1 before any control step, so APE starts there to line up with the reference).
    ape_reference "authors": APE and length ratio by authors_ruler over the poses after each
    control step (poses[skip + 1:]); path_length_m stays the whole path.
    lowest_error_mm / _deg: the smallest translation and the smallest rotation error (each on
    its own) over the poses after each control step, as the authors' scripts log them
    (`lowest_position_error`, `lowest_orientation_error`) and their eval_conv_pose.py reports
    them for the converged runs; None for a run without a step.
    Convergence is not judged here: the protocol's stop rules do (protocol.StopRules).
    """
    t0, r0 = pose_error(poses[0], T_goal)
    t1, r1 = pose_error(poses[-1], T_goal)
    stepped = [pose_error(p, T_goal) for p in poses[skip + 1 :]]
    out = {
        "initial_error_m": float(t0),
        "initial_error_deg": float(np.degrees(r0)),
        "end_error_mm": 1000.0 * float(t1),
        "end_error_deg": float(np.degrees(r1)),
        "path_length_m": path_length(poses),
        "lowest_error_mm": 1000.0 * float(min(t for t, _ in stepped)) if stepped else None,
        "lowest_error_deg": float(np.degrees(min(r for _, r in stepped))) if stepped else None,
    }
    tail = poses[skip:]
    if ape_reference == "authors":
        at, ar, out["length_ratio"] = authors_ruler(poses[skip + 1 :], T_goal)
        out["ape_cm"], out["ape_deg"] = 100.0 * at, float(np.degrees(ar))
        return out
    if ape_reference == "line" or reference is None:
        at, ar = ape_line(tail, T_goal)
    else:
        at, ar = ape_pbvs(tail, reference)
    out["ape_cm"], out["ape_deg"] = 100.0 * at, float(np.degrees(ar))
    if reference is not None:
        ref_len = path_length(reference)
        out["length_ratio"] = out["path_length_m"] / ref_len if ref_len > 0 else float("nan")
    return out

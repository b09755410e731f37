"""Per-run and per-method metrics of the servoing benchmark.

Per run (from pose sequences T_world_cam (N+1, 4, 4), iteration 0 = start pose):
    end error      final translation (mm) and rotation (deg) error to the desired pose
    converged      both final errors below `fraction` (10%) of the initial errors
    APE            mean over iterations of the distance to a reference trajectory at the same
                   iteration: translation (cm) and rotation (deg). Reference "pbvs": the ideal
                   PBVS run from the same start (after its end, its last pose); "line": the
                   straight segment start -> goal (closest point; rotation compared with the
                   slerp at that point's fraction of the segment).
    length ratio   camera path length / reference (PBVS) path length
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


def run_metrics(
    poses: np.ndarray,
    T_goal: np.ndarray,
    reference: np.ndarray | None,
    ape_reference: str = "pbvs",
    fraction: float = 0.1,
    skip: int = 0,
) -> dict:
    """Metrics of one run. poses (N+1, 4, 4) from the sampled start; reference: PBVS poses.

    skip: leading poses left out of APE (the rolled start of rotation compensation sits at
    index 1 before any control step, so APE starts there to line up with the reference).
    """
    t0, r0 = pose_error(poses[0], T_goal)
    t1, r1 = pose_error(poses[-1], T_goal)
    out = {
        "initial_error_m": float(t0),
        "initial_error_deg": float(np.degrees(r0)),
        "end_error_mm": 1000.0 * float(t1),
        "end_error_deg": float(np.degrees(r1)),
        "converged": bool(t1 < fraction * t0 and r1 < fraction * r0),
        "path_length_m": path_length(poses),
    }
    tail = poses[skip:]
    if ape_reference == "line" or reference is None:
        at, ar = ape_line(tail, T_goal)
    else:
        at, ar = ape_pbvs(tail, reference)
    out["ape_cm"], out["ape_deg"] = 100.0 * at, float(np.degrees(ar))
    if reference is not None:
        ref_len = path_length(reference)
        out["length_ratio"] = out["path_length_m"] / ref_len if ref_len > 0 else float("nan")
    return out

"""How often grasp-sim's initial rotation compensation picks the wrong turn, per score.

    PYTHONPATH=. OMP_NUM_THREADS=1 .venv/bin/python commands/bench_rotation_grasp.py \
        [--tasks grasp|grasp,box] [--trials N (the scene's)] [--instances mug,car_red]
        [--scores paper,buddies,geometric]
        [--backbone dense-sift] [--mask depth] [--renderer tiny] [--out rotation_grasp.json]

For each trial of the scene (the trial draws of grasp-sim: sim/grasp/trial.run_trial's
world.draw_setup and world.reset_for_trial for the repeat index and seed, so trial k of every
instance starts where grasp-sim's trial k starts), render the start view with its --mask and
decide the initial rotation with each score, from the same matches (each candidate angle is
matched once per quarter-turn mode). No servoing. --geometric-min-inliers 6 adds a column
"geometric:6" (RotationConfig.min_inliers 6 instead of 12: the start views of grasp-sim show
a small object, with few patches).

True roll: the trial's `ideal_deg` (geometry.closest_roll_deg: the roll about the optical axis that
best aligns the start camera with the ideal camera, the desired camera carried over to the
instance's true pose). A choice is WRONG when |wrap(angle - ideal)| > 45 deg (not the nearest
quarter turn; an undecided result rolls by 0 and is judged as 0). "wrong for the grasp" also
forgives turns that the category's grasp_symmetry makes equal (car: a half turn; mug: any).
As a cross-check, the score of the run configuration (the session controller's own
compensate_rotation) must give the same angle as its cached variant here ("check").
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

from vitvs_cli.config import GraspConfig
from vitvs_cli.geometry import closest_roll_deg
from vitvs_cli.rotation import SCORES, DenseCandidates, compensate_rotation
from vitvs_cli.runs import item_seed
from vitvs_cli.sim.grasp.scene import default_scene
from vitvs_cli.sim.grasp.trial import Session, object_mask, trial_plan
from vitvs_cli.sim.grasp.world import draw_setup


def wrong(angle: float, ideal: float, symmetry: int = 1) -> bool:
    """Not the nearest turn to `ideal`; with symmetry n >= 2, modulo 360/n; 0: never."""
    if symmetry == 0:
        return False
    period = 360.0 / max(symmetry, 1)
    e = (angle - ideal) % period
    return min(e, period - e) > 45.0


class CachedMatcher:
    """Matches each angle of one frame once (per quarter-turn mode), whatever score asks."""

    def __init__(self, inner):
        self.inner, self.selection, self.population = inner, inner.selection, inner.population
        self.cache: dict = {}

    def match_angles(self, current, angles, current_mask=None, keep_size=True):
        todo = [a for a in angles if (a, keep_size) not in self.cache]
        if todo:
            got = self.inner.match_angles(current, todo, current_mask, keep_size)
            self.cache.update({(a, keep_size): m for a, m in got.items()})
        return {a: self.cache[(a, keep_size)] for a in angles}


def bench_task(task: str, args) -> list[dict]:
    sc = default_scene(task)
    if args.trials is not None:
        sc = sc.with_trials(args.trials)
    names = [n for n in (args.instances or "").split(",") if n]
    if names:
        keep = [n for c in sc.categories for n in c.instances if n in names]
        if not keep:
            return []
        sc = sc.select(None, keep)
    cfg = GraspConfig.for_scene(  # the quarter-turn decision alone: no fine roll
        sc,
        backbone=args.backbone,
        mask=args.mask,
        renderer=args.renderer,
        seed=args.seed,
        rotation_fine=False,
    )
    t0 = time.perf_counter()
    session = Session(sc, cfg)
    print(f"{task}: session built in {time.perf_counter() - t0:.1f} s", flush=True)
    world = session.world
    matchers = {}
    rows = []
    try:
        for spec in trial_plan(sc):
            des = session.desired[spec.category]
            ctrl = des.controller
            if spec.category not in matchers:
                desired = ctrl.extractor.describe([ctrl.desired_rgb])
                matchers[spec.category] = DenseCandidates(
                    ctrl.extractor, desired, cfg.controller.cutoff, ctrl.desired_mask
                )
            # the start of run_trial, without servoing
            ctrl.reset(seed=item_seed(cfg.seed, spec.index))
            s = draw_setup(sc, spec.category, spec.index, cfg.seed)
            q0 = session.q_start if sc.kind == "grasp" and session.q_start is not None else des.q
            T_obj = world.reset_for_trial(spec.instance, s.T_world_place, s.T_world_base, q0)
            uid = world.objects[spec.instance]
            T_ideal = T_obj @ _inv(des.T_world_ref) @ des.T_world_cam
            frame = world.render()
            mask = object_mask(cfg.mask, frame, uid, session.K, session.depth_cfg)[0]
            ideal = closest_roll_deg(frame.T_world_cam, T_ideal)
            cat = sc.category(spec.category)
            m = CachedMatcher(matchers[spec.category])
            row = {
                "task": task,
                "trial": spec.trial,
                "category": spec.category,
                "instance": spec.instance,
                "same_instance": spec.instance == des.reference,
                "ideal_deg": ideal,
                "grasp_symmetry": cat.grasp_symmetry,
                "scores": {},
            }
            for score in args.variants:
                name, _, n = score.partition(":")
                rc = cfg.controller.replace(rotation_score=name).rotation
                if n:  # geometric:N -- min_inliers N instead of the default
                    rc = replace(rc, min_inliers=int(n))
                res = compensate_rotation(m, frame.rgb, config=rc, current_mask=mask)
                row["scores"][score] = {
                    "angle_deg": res.angle_deg,
                    "decided": res.decided,
                    "margin": res.to_dict()["margin"],
                    "recheck": res.recheck,
                    "wrong": wrong(res.angle_deg, ideal),
                    "wrong_for_grasp": wrong(res.angle_deg, ideal, cat.grasp_symmetry),
                }
            own = ctrl.compensate_rotation(frame.rgb, mask)  # the trial's own path
            row["check"] = own.angle_deg == row["scores"].get(own.score, {}).get("angle_deg")
            rows.append(row)
            print(
                f"  {spec.trial:5d} {spec.instance:13s} ideal {ideal:7.1f}  "
                + "  ".join(f"{k} {v['angle_deg']:g}" for k, v in row["scores"].items()),
                flush=True,
            )
    finally:
        session.close()
    return rows


def _inv(T):
    from vitvs_cli.geometry import invert

    return invert(T)


def summarize(rows: list[dict], scores) -> dict:
    out = {}
    groups: dict[str, list[dict]] = {}
    for r in rows:
        for key in ("all", r["category"], "same" if r["same_instance"] else "unseen"):
            groups.setdefault(key, []).append(r)
    for key, rs in groups.items():
        out[key] = {
            s: {
                "n": len(rs),
                "wrong": sum(r["scores"][s]["wrong"] for r in rs),
                "wrong_for_grasp": sum(r["scores"][s]["wrong_for_grasp"] for r in rs),
                "undecided": sum(not r["scores"][s]["decided"] for r in rs),
                "margin_rule": sum(r["scores"][s]["recheck"] for r in rs),
            }
            for s in scores
        }
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default="grasp", help="grasp and/or box, comma-separated")
    p.add_argument("--trials", type=int, default=None, help="trials per instance (scene's)")
    p.add_argument("--instances", default=None, help="comma-separated instances (all)")
    p.add_argument("--scores", default=",".join(SCORES))
    p.add_argument(
        "--geometric-min-inliers",
        default="",
        help="comma-separated min_inliers values: an extra geometric:N column each",
    )
    p.add_argument("--backbone", default="dense-sift")
    p.add_argument("--mask", default="depth")
    p.add_argument("--renderer", default="tiny", help="tiny (deterministic), egl or auto")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("rotation_grasp.json"))
    args = p.parse_args(argv)
    args.scores = [s for s in args.scores.split(",") if s]
    bad = [s for s in args.scores if s not in SCORES]
    if bad:
        p.error(f"unknown score(s) {', '.join(bad)}; expected {', '.join(SCORES)}")
    extra = [f"geometric:{int(n)}" for n in args.geometric_min_inliers.split(",") if n]
    args.variants = [*args.scores, *extra]
    rows = []
    t0 = time.perf_counter()
    for task in [t for t in args.tasks.split(",") if t]:
        rows += bench_task(task, args)
    summary = summarize(rows, args.variants)
    result = {
        "backbone": args.backbone,
        "mask": args.mask,
        "renderer": args.renderer,
        "seed": args.seed,
        "trials_per_instance": args.trials,
        "wrong": "|wrap(angle - ideal_deg)| > 45 deg (not the nearest quarter turn)",
        "seconds": time.perf_counter() - t0,
        "summary": summary,
        "rows": rows,
    }
    args.out.write_text(json.dumps(result, indent=1))
    print(f"\n{'group':10s} " + " ".join(f"{s:>22s}" for s in args.variants))
    for key, per in summary.items():
        cells = [
            f"{v['wrong']:2d}/{v['n']:<3d} (grasp {v['wrong_for_grasp']:2d}, und {v['undecided']})"
            for v in per.values()
        ]
        print(f"{key:10s} " + " ".join(f"{c:>22s}" for c in cells))
    print(f"cross-check with the trial's own decision: {sum(r['check'] for r in rows)}/{len(rows)}")
    print(f"wrote {args.out} ({result['seconds']:.0f} s)")


if __name__ == "__main__":
    main()

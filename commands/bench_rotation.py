"""How often initial rotation compensation picks the wrong turn (a benchmark, not a test).

    PYTHONPATH=. OMP_NUM_THREADS=1 .venv/bin/python commands/bench_rotation.py \
        [--poses 200] [--poster photo.png] [--backbones dense-sift,orb] [--perturb none]
        [--ways image,roll] [--ks 24,48] [--scores paper,geometric] [--features authors]
        [--quarter-turns default|keep|swap] [--texture-filter bilinear|mipmap]
        [--out rotation_bench.json (none: no file)]

On the planar-poster scene (assets/scenes/poster.toml; --poster replaces its texture), for the
first N of the paper's 500 start poses, decide the initial rotation both ways servo-sim can:

    image  (servo-sim --protocol strict, `vitvs rotate`): render the start view once and rotate
           the IMAGE by each candidate angle (quarter turns cut the ends of the long side or
           swap width and height, --quarter-turns; other angles leave grey corners), then match
           each rotated image against the desired view;
    roll   (servo-sim --protocol authors, the authors' find_and_set_best_pose): roll the CAMERA
           by each candidate angle about its optical axis and render each view
           (servo_run.RolledViews): no cut corners, no stretch, a full view of the scene.

Each way matches every candidate once; every score variant decides from those same matches:
`paper` at each K of --ks (mean similarity of the K pairs the controller would pick: dense K
random best buddies, sparse the K closest), and each other score of --scores (buddies,
geometric) with its default margin rule. Seeds as servo-sim's: the paper selection uses the
configuration seed for `image` (the controller's RotationConfig) and item_seed(seed, pose) for
`roll` (servo_run.compensate_by_roll); for `roll` the paper score has no fallback angles, as
there. Perturbed textures (--perturb authors|clipped): the authors' texture stream, texture
i + 1 for pose i (sim/perturb.AuthorsTextures, what --protocol authors uses), or with
--perturb-source seeded one per-pose seed as --protocol strict draws it.

True roll: the camera roll a (about the start camera's +z, the optical axis, applied as
T_world_cam @ Rz(a), exactly as servo-sim applies a compensation) that leaves the smallest
rotation to the goal: with R = R_world_cam^T R_world_goal, a* maximises trace(Rz(a)^T R), i.e.
a* = atan2(R[1,0] - R[0,1], R[0,0] + R[1,1]) (the twist of R about z; for R = Rz(t) it is t).
A choice is WRONG when |wrap(angle - a*)| > 45 deg: for a quarter turn that is "not the
nearest quarter turn to a*" (an undecided result rolls by 0 and is judged as 0). Poses whose
a* lies within 5 deg of a 45 deg boundary are also counted without ("unambiguous").
As a cross-check the image rotation is also measured: the angle of the least-squares
similarity that maps the desired view's pixels to the start view's (through the poster's
homographies, over a grid of poster points seen in both), counted where its nearest quarter
turn differs from a*'s.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from vitvs_cli.features import DenseExtractor
from vitvs_cli.features.dense_sift import DenseSiftBackbone
from vitvs_cli.features.sparse import FEATURE_PRESETS, SparseMatcher
from vitvs_cli.geometry import closest_roll_deg, wrap_deg
from vitvs_cli.rotation import (
    SCORES,
    DenseCandidates,
    RotationConfig,
    SparseCandidates,
    compensate_rotation,
)
from vitvs_cli.runs import item_seed
from vitvs_cli.sim.perturb import MODES, AuthorsTextures, perturb
from vitvs_cli.sim.poses import benchmark_poses
from vitvs_cli.sim.poster import TEXTURE_FILTERS, PosterRenderer
from vitvs_cli.sim.scene import load_scene
from vitvs_cli.sim.servo_run import RolledViews, strict_perturb_seed

WAYS = ("image", "roll")


def is_wrong(angle_deg: float, true_deg: float) -> bool:
    """The chosen roll is not the quarter turn nearest to the true roll (> 45 deg off)."""
    return abs(wrap_deg(angle_deg - true_deg)) > 45.0


def image_roll_deg(renderer: PosterRenderer, T_start, T_goal, size, tex_hw) -> float | None:
    """Counter-clockwise angle (as displayed) to rotate the start view by to match the
    desired one: least-squares similarity start -> desired over poster points seen in both."""
    th, tw = tex_hw
    uu, vv = np.meshgrid(np.linspace(0, tw - 1, 25), np.linspace(0, th - 1, 25))
    q = np.column_stack([uu.ravel(), vv.ravel(), np.ones(uu.size)])
    pts = []
    for T in (T_start, T_goal):
        p = q @ renderer.homography(T, (th, tw)).T
        ok = p[:, 2] > 1e-9
        pts.append((np.where(ok[:, None], p[:, :2] / np.where(ok, p[:, 2], 1.0)[:, None], 0), ok))
    h, w = size
    (ps, oks), (pg, okg) = pts
    inside = oks & okg
    for p in (ps, pg):
        inside &= (p[:, 0] >= 0) & (p[:, 0] < w) & (p[:, 1] >= 0) & (p[:, 1] < h)
    if inside.sum() < 6:
        return None
    a, b = ps[inside] - ps[inside].mean(0), pg[inside] - pg[inside].mean(0)
    # complex least squares b ~ z a: the angle of z in image axes (v down) is clockwise
    za, zb = a[:, 0] + 1j * a[:, 1], b[:, 0] + 1j * b[:, 1]
    z = np.vdot(za, zb)
    return -math.degrees(math.atan2(z.imag, z.real))


class CachedMatcher:
    """Matches each angle of one frame once, whatever the variant asks for.

    by_size: the cache tells quarter turns kept in size from swapped ones (the image way);
    the roll way renders each view whole, so keep_size does not change its matches."""

    def __init__(self, inner, by_size: bool = True):
        self.inner, self.selection, self.population = inner, inner.selection, inner.population
        self.by_size = by_size
        self.cache: dict = {}
        self.seconds = 0.0

    def reset(self):
        self.cache = {}

    def _key(self, a, keep_size):
        return (a, keep_size) if self.by_size else (a, None)

    def match_angles(self, current, angles, current_mask=None, keep_size=True):
        todo = [a for a in angles if self._key(a, keep_size) not in self.cache]
        if todo:
            t0 = time.perf_counter()
            got = self.inner.match_angles(current, todo, current_mask, keep_size)
            self.seconds += time.perf_counter() - t0
            self.cache.update({self._key(a, keep_size): m for a, m in got.items()})
        return {a: self.cache[self._key(a, keep_size)] for a in angles}


def variants(ks: list[int], scores: list[str], way: str, keep: bool | None) -> dict:
    """{name: RotationConfig} of one way (seed set per pose by the caller)."""
    out = {}
    for s in scores:
        if s == "paper":
            for k in ks:
                cfg = RotationConfig(score="paper", scoring_pairs=k, keep_size=keep)
                if way == "roll":  # servo_run.compensate_by_roll: no fallback angles
                    cfg = replace(cfg, fallback_angles=0)
                out[f"paper K={k}"] = cfg
        else:
            out[s] = RotationConfig(score=s, keep_size=keep)
    return out


def _csv(text: str, allowed, name: str) -> list[str]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    bad = [t for t in items if t not in allowed]
    if not items or bad:
        raise SystemExit(f"--{name}: expected a comma list of {', '.join(allowed)}, got {text!r}")
    return items


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=200, help="first N of the 500 poses")
    ap.add_argument("--poster", type=Path, default=None, help="texture image (default built-in)")
    ap.add_argument("--backbones", default="dense-sift,orb", help="dense-sift, sift, orb, akaze")
    ap.add_argument("--perturb", default="none", help="comma list of none, authors, clipped")
    ap.add_argument(
        "--perturb-source",
        choices=("authors", "seeded"),
        default="authors",
        help="perturbed textures: the authors' stream (texture i + 1 for pose i) or a "
        "per-pose seed (--protocol strict)",
    )
    ap.add_argument("--seed", type=int, default=0, help="servo-sim's configuration seed")
    ap.add_argument("--ways", default="image,roll", help="image (rotated image), roll (camera)")
    ap.add_argument("--ks", default="24,48", help="K of the paper score (comma list)")
    ap.add_argument("--scores", default="paper,geometric", help="paper, buddies, geometric")
    ap.add_argument(
        "--features",
        choices=FEATURE_PRESETS,
        default="authors",
        help="sparse feature budget (authors: ORB 1000, servo-sim --protocol authors)",
    )
    ap.add_argument(
        "--quarter-turns",
        choices=("default", "keep", "swap"),
        default="default",
        help="image way: keep within the image size, swap (np.rot90), or each score's own",
    )
    ap.add_argument("--texture-filter", choices=TEXTURE_FILTERS, default="bilinear")
    ap.add_argument("--out", type=Path, default=None, help="JSON with every choice")
    args = ap.parse_args(argv)
    if not 1 <= args.poses <= 500:
        raise SystemExit(f"--poses must be 1..500, got {args.poses}")
    args.backbones = _csv(args.backbones, ("dense-sift", "sift", "orb", "akaze"), "backbones")
    args.perturb = _csv(args.perturb, ("none", *MODES), "perturb")
    args.ways = _csv(args.ways, WAYS, "ways")
    args.scores = _csv(args.scores, SCORES, "scores")
    try:
        args.ks = [int(k) for k in args.ks.split(",")]
    except ValueError:
        raise SystemExit(f"--ks: expected a comma list of integers, got {args.ks!r}") from None
    if any(k < 1 for k in args.ks):
        raise SystemExit(f"--ks: every K must be >= 1, got {args.ks}")
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    scene = load_scene()
    if args.poster is not None:
        scene = scene.with_overrides(poster_image=args.poster)
    texture = scene.load_texture()
    renderer = PosterRenderer(scene, texture, texture_filter=args.texture_filter)
    T_goal = scene.T_world_desired
    poses = benchmark_poses(args.poses)
    size = scene.intrinsics.size
    keep = {"default": None, "keep": True, "swap": False}[args.quarter_turns]

    truth = [closest_roll_deg(T, T_goal) for T in poses]
    img = [image_roll_deg(renderer, T, T_goal, size, texture.shape[:2]) for T in poses]
    disagree = sum(
        1
        for a, b in zip(truth, img, strict=True)
        if b is not None and round(a / 90.0) % 4 != round(b / 90.0) % 4
    )
    ambiguous = [abs(abs(wrap_deg(a)) % 90.0 - 45.0) < 5.0 for a in truth]
    streams = {m: AuthorsTextures(texture, mode=m) for m in args.perturb if m != "none"}

    def renderer_for(pmode: str, i: int) -> PosterRenderer:
        if pmode == "none":
            return renderer
        if args.perturb_source == "authors":
            return renderer.with_texture(streams[pmode].get(i))
        seed = strict_perturb_seed(args.seed, i)
        return renderer.with_texture(perturb(texture, seed, mode=pmode))

    rows, records = [], []
    t_all = time.perf_counter()
    for bname in args.backbones:
        grey = bname != "dense-sift"
        desired = renderer.render(T_goal, grey=grey).image
        if bname == "dense-sift":
            ex = DenseExtractor(DenseSiftBackbone(308), beta=1)
            inner = DenseCandidates(ex, ex.describe([desired]))
        else:
            sp = SparseMatcher(bname, 24, features=args.features)
            inner = SparseCandidates(sp, sp.detect(desired))
        for pmode in args.perturb:
            for way in args.ways:
                vs = variants(args.ks, args.scores, way, keep if way == "image" else None)
                counts = {k: {"wrong": 0, "wrong_unamb": 0, "undecided": 0} for k in vs}
                t0 = time.perf_counter()
                for i, T in enumerate(poses):
                    r = renderer_for(pmode, i)
                    if way == "image":
                        matcher = CachedMatcher(inner)
                        current, seed = r.render(T, grey=grey).image, args.seed
                    else:
                        matcher = CachedMatcher(RolledViews(inner, r, grey), by_size=False)
                        current, seed = T, item_seed(args.seed, i)
                    rec = {"pose": i, "true_roll_deg": truth[i], "image_roll_deg": img[i]}
                    for k, cfg in vs.items():
                        res = compensate_rotation(matcher, current, config=replace(cfg, seed=seed))
                        wrong = is_wrong(res.angle_deg, truth[i])
                        c = counts[k]
                        c["wrong"] += wrong
                        c["wrong_unamb"] += wrong and not ambiguous[i]
                        c["undecided"] += not res.decided
                        d = res.to_dict()
                        rec[k] = {
                            "angle_deg": res.angle_deg,
                            "wrong": bool(wrong),
                            "decided": res.decided,
                            "margin": d["margin"],
                            "candidates": d["candidates"],
                        }
                    records.append({"backbone": bname, "perturb": pmode, "way": way, **rec})
                dt = time.perf_counter() - t0
                for k in vs:
                    rows.append((bname, pmode, way, k, counts[k], dt))
                print(f"  {bname} {pmode} {way}: {dt:.0f} s", file=sys.stderr, flush=True)
    n = len(poses)
    n_unamb = n - sum(ambiguous)
    print(
        f"poster: {args.poster or 'built-in textures.poster(0)'}; first {n} poses "
        f"({n_unamb} unambiguous); texture filter {args.texture_filter}; sparse features "
        f"{args.features}; image-way quarter turns: {args.quarter_turns}"
        + (f"; perturbed textures: {args.perturb_source}" if args.perturb != ["none"] else "")
    )
    print(f"true roll vs image roll: nearest quarter turns differ on {disagree} of {n} poses")
    print(
        f"| backbone | perturb | way | score | wrong of {n} | wrong of {n_unamb} unambiguous "
        f"| undecided | s/pose (way) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for bname, pmode, way, k, c, dt in rows:
        print(
            f"| {bname} | {pmode} | {way} | {k} | {c['wrong']} | {c['wrong_unamb']} "
            f"| {c['undecided']} | {dt / n:.2f} |"
        )
    print(f"total {time.perf_counter() - t_all:.0f} s")
    if args.out is not None:
        summary = [
            {"backbone": b, "perturb": p, "way": w, "score": k, **c, "seconds": dt}
            for b, p, w, k, c, dt in rows
        ]
        args.out.write_text(json.dumps({"rows": summary, "records": records}, indent=1))


if __name__ == "__main__":
    main()

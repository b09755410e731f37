"""Time PosterRenderer renders of one frame over benchmark poses: colour + depth (+ mask, which
comes with the colour warp), and the grey render the classical baselines use.

    .venv/bin/python commands/bench_render.py [--n 200] [--repeat 3] [--threads N]
        [--filter bilinear|mipmap|both] [--poster IMAGE]

Prints the median and mean milliseconds per frame (depth is lazy in a Frame: it is read here,
so it is timed). --threads sets cv2.setNumThreads
(default: leave OpenCV's own choice). --filter: the renderer's texture_filter (both: one
after the other, the same poses); --poster: another poster image for the default scene.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout

from vitvs_cli.io import read_image
from vitvs_cli.sim.poses import benchmark_poses
from vitvs_cli.sim.poster import TEXTURE_FILTERS, PosterRenderer
from vitvs_cli.sim.scene import load_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="number of benchmark poses (<= 500)")
    ap.add_argument("--repeat", type=int, default=3, help="passes over the poses")
    ap.add_argument("--threads", type=int, default=None, help="cv2.setNumThreads value")
    ap.add_argument("--filter", default="bilinear", choices=(*TEXTURE_FILTERS, "both"))
    ap.add_argument("--poster", default=None, help="poster image (default: the scene's)")
    args = ap.parse_args()
    if args.threads is not None:
        cv2.setNumThreads(args.threads)
    scene = load_scene()
    texture = None if args.poster is None else read_image(args.poster)
    filters = TEXTURE_FILTERS if args.filter == "both" else (args.filter,)
    for f in filters:
        renderer = PosterRenderer(scene, texture, texture_filter=f)
        h, w = renderer.texture.shape[:2]
        print(f"texture {w}x{h}, texture_filter {f}")
        bench(renderer, args)


def bench(renderer: PosterRenderer, args) -> None:
    poses = list(benchmark_poses(args.n)) + [renderer.scene.T_world_desired]
    variants = {
        "rgb + depth + mask": lambda T: renderer.render(T).depth,
        "grey": lambda T: renderer.render(T, grey=True),
        "grey + depth": lambda T: renderer.render(T, grey=True).depth,
    }
    for name, fn in variants.items():
        for T in poses[:10]:  # warm-up
            fn(T)
        times = []
        for _ in range(args.repeat):
            for T in poses:
                t0 = time.perf_counter()
                fn(T)
                times.append((time.perf_counter() - t0) * 1e3)
        print(
            f"render 640x480 {name}: {len(times)} frames, cv2 threads {cv2.getNumThreads()}: "
            f"median {statistics.median(times):.3f} ms, mean {statistics.fmean(times):.3f} ms, "
            f"max {max(times):.3f} ms"
        )


if __name__ == "__main__":
    main()

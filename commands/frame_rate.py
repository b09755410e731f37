"""Control-loop frame rate per configuration (the paper's Fig. 4): a benchmark, not a test.

    .venv/bin/python commands/frame_rate.py [--models s,b,l,g] [--sizes 224,308,448,518]
        [--betas 0,1,2] [--baselines sift,orb,akaze,dense-sift] [--repeats 10] [--warmup 2]
        [--threads N] [--device cpu|cuda] [--refine none|MODE]
        [--out runs/frame_rate/frame_rate.jsonl]

Times one control step, ViTVS.step(rgb, depth) (features of the current frame, matching, the
IBVS law, and the refine stage with --refine other than none; rendering excluded), on a
rendered view of the planar-poster scene 2 cm and 5 deg away from the desired pose, for DINOv2
ViT-{S,B,L,G}/14 x input size x binning beta, the sparse baselines (SIFT, ORB, AKAZE: full
image, size and beta do not apply) and dense-sift (size x beta). DINOv2 runs with RANDOM
weights ("random weights, timing only"): the figures are speeds, never results. --refine none
(the default) times the paper's loop, whatever the library's default refine mode; another mode
adds its stage to the dense configurations.

Output: JSONL, one line per configuration, appended and flushed as each one finishes, so a
killed sweep keeps what it timed; configurations already in the file for this machine are
skipped (--overwrite starts again). Fields: kind ("frame_rate"), method, backbone,
input_size, beta and refine (null for the sparse baselines), weights, device, repeats, warmup,
control_loop_ms {median, mean, std, min, max}, fps_median, stages_ms (median per stage),
pairs_median, view, machine {description, host, cpu, cores, platform, python, torch, threads,
device, device_name}, vitvs_version, timestamp (UTC). `vitvs report DIR` turns the file into
the Fig. 4 plot and a table of frames per second.

The full sweep (4 models x 4 sizes x 3 betas + baselines) takes hours on a small CPU; restrict
it, e.g. --models s --sizes 224,308 --betas 0 --repeats 3.
"""

from __future__ import annotations

import argparse
import datetime
import gc
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from vitvs_cli import __version__
from vitvs_cli.controllers import ViTVS, ViTVSConfig
from vitvs_cli.geometry import make_T
from vitvs_cli.refine import REFINE_MODES
from vitvs_cli.sim.poster import PosterRenderer
from vitvs_cli.sim.scene import DEFAULT_SCENE_FILE, load_scene

SPARSE = ("sift", "orb", "akaze")
RANDOM_LABEL = "random weights, timing only"
VIEW = "poster scene 640x480, 2 cm and 5 deg from the desired pose"


def _list(s: str, cast=str) -> list:
    return [cast(x.strip()) for x in s.split(",") if x.strip() and x.strip() != "none"]


def model_name(m: str) -> str:
    """s, b, l, g (or s_reg, ...) -> dinov2_vit{m}14[_reg]; full names pass through."""
    if m.startswith("dinov2_"):
        return m
    size, _, reg = m.partition("_")
    return f"dinov2_vit{size}14" + (f"_{reg}" if reg else "")


def configurations(args) -> list[dict]:
    """Every configuration of the sweep, DINOv2 first (small to large)."""
    out = []
    for m in args.models:
        for s in args.sizes:
            for b in args.betas:
                out.append(
                    {"method": "vitvs", "backbone": model_name(m), "input_size": s, "beta": b}
                    | {"refine": args.refine}
                )
    for base in args.baselines:
        if base in SPARSE:
            out.append(
                {"method": base, "backbone": base, "input_size": None, "beta": None}
                | {"refine": None}
            )
        elif base == "dense-sift":
            for s in args.sizes:
                for b in args.betas:
                    out.append(
                        {"method": "vitvs", "backbone": base, "input_size": s, "beta": b}
                        | {"refine": args.refine}
                    )
        else:
            sys.exit(f"frame_rate: unknown baseline {base!r} (sift, orb, akaze, dense-sift)")
    return out


def machine(device: str) -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    dev_name = torch.cuda.get_device_name(0) if device.startswith("cuda") else "CPU"
    threads = torch.get_num_threads()
    return {
        "description": f"{cpu} ({cores} cores), {dev_name}, torch {torch.__version__}, "
        f"{threads} threads",
        "host": platform.node(),
        "cpu": cpu,
        "cores": cores,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "threads": threads,
        "device": device,
        "device_name": dev_name,
    }


def views():
    """(desired frame, current frame, intrinsics) of the poster scene."""
    scene = load_scene(DEFAULT_SCENE_FILE)
    renderer = PosterRenderer(scene, scene.load_texture())
    T_goal = scene.T_world_desired
    a = np.deg2rad(5.0)
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    T_cur = T_goal @ make_T(R, np.array([0.02, 0.0, 0.0]))
    return renderer.render(T_goal), renderer.render(T_cur), scene.intrinsics


def device_of(cfg: dict, args) -> str:
    """DINOv2 runs on --device; dense-sift and the sparse baselines always on the CPU."""
    return args.device if cfg["backbone"].startswith("dinov2") else "cpu"


def time_one(cfg: dict, desired, current, K, args) -> dict:
    dinov2 = cfg["backbone"].startswith("dinov2")
    vcfg = ViTVSConfig(
        backbone=cfg["backbone"],
        input_size=cfg["input_size"] or 308,
        beta=cfg["beta"] if cfg["beta"] is not None else 1,
        weights="random" if dinov2 else None,
        device=device_of(cfg, args),
        **({"refine": cfg["refine"]} if cfg["refine"] is not None else {}),
    )
    vs = ViTVS(desired.rgb, K, vcfg)
    cuda = args.device.startswith("cuda")

    def step():
        t0 = time.perf_counter()
        out = vs.step(current.rgb, current.depth)
        if cuda:
            torch.cuda.synchronize()
        return time.perf_counter() - t0, out

    for _ in range(args.warmup):
        step()
    totals, stages, pairs = [], {}, []
    for _ in range(args.repeats):
        dt, out = step()
        totals.append(1000.0 * dt)
        pairs.append(len(out.correspondences))
        for k, v in out.timings.items():
            stages.setdefault(k, []).append(1000.0 * v)
    med = statistics.median(totals)
    return {
        "kind": "frame_rate",
        **cfg,
        "weights": RANDOM_LABEL if dinov2 else "none (no learned weights)",
        "device": vcfg.device,
        "repeats": args.repeats,
        "warmup": args.warmup,
        "control_loop_ms": {
            "median": med,
            "mean": statistics.fmean(totals),
            "std": statistics.pstdev(totals),
            "min": min(totals),
            "max": max(totals),
        },
        "fps_median": 1000.0 / med,
        "stages_ms": {k: statistics.median(v) for k, v in stages.items()},
        "pairs_median": statistics.median(pairs),
        "view": VIEW,
    }


def _d(v) -> str:
    return "-" if v is None else str(v)


def _key(rec: dict) -> str:
    return json.dumps(
        [rec["machine"]["description"], rec["device"]]
        + [rec.get(k) for k in ("method", "backbone", "input_size", "beta", "refine")]
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=_list, default=_list("s,b,l,g"), help="s,b,l,g or none")
    ap.add_argument("--sizes", type=lambda s: _list(s, int), default=[224, 308, 448, 518])
    ap.add_argument("--betas", type=lambda s: _list(s, int), default=[0, 1, 2])
    ap.add_argument(
        "--baselines", type=_list, default=_list("sift,orb,akaze,dense-sift"), help="or none"
    )
    ap.add_argument("--repeats", type=int, default=10, help="timed steps per configuration")
    ap.add_argument("--warmup", type=int, default=2, help="untimed steps first")
    ap.add_argument("--threads", type=int, default=None, help="torch/OpenCV threads")
    ap.add_argument("--device", default="cpu", help="torch device of the dense backbones")
    ap.add_argument("--out", type=Path, default=Path("runs/frame_rate/frame_rate.jsonl"))
    ap.add_argument(
        "--refine", default="none", choices=REFINE_MODES, help="dense rows (none: the paper's)"
    )
    ap.add_argument("--overwrite", action="store_true", help="start the file again")
    ap.add_argument("--dry-run", action="store_true", help="list the configurations only")
    args = ap.parse_args()
    if args.repeats < 1 or args.warmup < 0:
        sys.exit("frame_rate: --repeats must be >= 1 and --warmup >= 0")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        sys.exit(f"frame_rate: --device {args.device} but CUDA is not available")
    if args.threads is not None:
        import cv2

        torch.set_num_threads(args.threads)
        cv2.setNumThreads(args.threads)
    todo = configurations(args)
    mach = machine(args.device)
    if args.overwrite and args.out.exists():
        args.out.unlink()
    done = set()
    if args.out.exists():
        for line in args.out.read_text().splitlines():
            try:
                rec = json.loads(line)
                done.add(_key(rec))
            except (json.JSONDecodeError, KeyError, TypeError):
                continue
    print(f"frame_rate: {len(todo)} configuration(s) on {mach['description']}", flush=True)
    if args.dry_run:
        for c in todo:
            print(f"  {c['backbone']} S={_d(c['input_size'])} beta={_d(c['beta'])}")
        return
    args.out.parent.mkdir(parents=True, exist_ok=True)
    desired, current, K = views()
    for c in todo:
        if _key({**c, "machine": mach, "device": device_of(c, args)}) in done:
            print(
                f"  skip {c['backbone']} S={_d(c['input_size'])} beta={_d(c['beta'])} "
                f"(already in {args.out})"
            )
            continue
        rec = time_one(c, desired, current, K, args)
        gc.collect()  # free the model before building the next one
        rec.update(
            machine=mach,
            vitvs_version=__version__,
            timestamp=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        )
        with open(args.out, "a") as f:
            f.write(json.dumps(rec) + "\n")
            f.flush()
            os.fsync(f.fileno())
        print(
            f"  {c['backbone']:<16} S={_d(c['input_size']):<4} beta={_d(c['beta']):<4} "
            f"{rec['control_loop_ms']['median']:8.1f} ms  {rec['fps_median']:7.2f} fps",
            flush=True,
        )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

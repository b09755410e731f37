"""The `vitvs` command line. Thin: parse options, call one library function, write, print paths.

Errors: every VitvsError and every usage error becomes one line on stderr and exit code 2
(usage: bad options or input files) or 1 (runtime), without a traceback.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import signal
import sys
import time
import warnings
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from . import __version__
from .config import GraspConfig, ServoConfig, ViTVSConfig, finite_or_none
from .errors import (
    ConfigError,
    InputFileError,
    ShapeError,
    VitvsError,
    VitvsUsageError,
    VitvsWarning,
)
from .io import refuse_overwriting
from .io import write_all as _write_all

# Defaults come from the configuration dataclasses (class attributes hold the defaults).
V, S, G = ViTVSConfig, ServoConfig, GraspConfig

app = typer.Typer(
    name="vitvs",
    help="Visual servoing with pretrained Vision Transformer features (ViT-VS).",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)
weights_app = typer.Typer(help="Find or download pretrained DINOv2 weights.", no_args_is_help=True)
app.add_typer(weights_app, name="weights")

# Shared options -----------------------------------------------------------------------------
Backbone = Annotated[
    str,
    typer.Option(
        "--backbone",
        "-b",
        help="dinov2_vit{s,b,l,g}14[_reg] (needs weights), dense-sift (offline), sift, orb, akaze",
    ),
]
Size = Annotated[int, typer.Option("--size", help="network input S x S (multiple of 14, 224..518)")]
Beta = Annotated[int, typer.Option("--beta", help="feature binning hierarchy (0 = none)")]
Pairs = Annotated[int, typer.Option("--pairs", "-k", help="number of correspondences K")]
Cutoff = Annotated[float, typer.Option(help="min normalised cyclical distance (1 = best buddies)")]
Seed = Annotated[int, typer.Option(help="seed of the random pair selection")]
Weights = Annotated[
    Path | None,
    typer.Option(help="DINOv2 weights: official .pth file or Hugging Face directory"),
]
Layer = Annotated[int, typer.Option(help="ViT block whose output is used (0-indexed)")]
Facet = Annotated[str, typer.Option(help="token or key")]
Stride = Annotated[int, typer.Option(help="patch-embedding stride (14, or 7 for overlap)")]
DesiredMask = Annotated[Path | None, typer.Option(help="foreground mask of the desired image")]
CurrentMask = Annotated[Path | None, typer.Option(help="foreground mask of the current image")]
Rrd = Annotated[Path | None, typer.Option("--rrd", help="write a Rerun recording (.rrd)")]
Refine = Annotated[
    str | None,
    typer.Option(
        "--refine",
        metavar="MODE",
        help="refine the dense pairs below the patch grid: none (the paper's method), subpatch, "
        "stride, local, guided  [default: local; none with a sparse backbone: sift, orb, akaze]",
        show_default=False,
    ),
]
RefineOption = Annotated[
    list[str] | None,
    typer.Option(
        "--refine-option",
        metavar="KEY=VALUE",
        help="any other refine option (vitvs_cli/refine.py RefineConfig), repeatable, "
        "e.g. engage_below=2 or local_method=lk",
    ),
]
RotationScore = Annotated[
    str | None,
    typer.Option(
        "--rotation-score",
        metavar="SCORE",
        help="rotation compensation score: paper (the authors' mean similarity), buddies or "
        "geometric (the share of pairs one similarity transform explains). Default: geometric, "
        "paper in grasp-sim (measured: README, rotation under Benchmarks); the paper's method "
        "is paper",
        show_default=False,
    ),
]

RotationFine = Annotated[
    bool | None,
    typer.Option(
        "--rotation-fine/--no-rotation-fine",
        help="after the quarter turn, also roll by the residual that a similarity fitted to the "
        "winner's pairs finds (up to 45 deg; kept with 12 inliers). Default: on with a dense "
        "backbone, off with sift, orb or akaze and in grasp-sim. An extension beyond the "
        "paper, which rolls by quarter turns only (its method: --refine none "
        "--no-rotation-fine --rotation-score paper)",
    ),
]

RotationRecheck = Annotated[
    str,
    typer.Option(
        "--rotation-recheck",
        metavar="MODE",
        help="re-check the roll once the feature error stops falling: off, margin (only when "
        "the initial margin rule fired) or always; a roll by the winning turn. An extension "
        "beyond the paper (the authors compensate once, before servoing); in servo-sim also "
        "under --protocol authors",
    ),
]
RotationRecheckWindow = Annotated[
    int,
    typer.Option(
        "--rotation-recheck-window",
        metavar="N",
        help="re-check: the feature error has stopped falling when its best value over the "
        "last N steps is not 5% below the best before them",
    ),
]


def _check_recheck(recheck: str, compensates: bool, why: str) -> None:
    if recheck != "off" and not compensates:
        raise VitvsUsageError(f"--rotation-recheck {recheck} needs {why}")


def _load_pair(desired: Path | None, current: Path | None):
    """Both images, or the built-in pair when neither is given. Returns (d, c, H or None)."""
    from .io import read_image

    if desired is None and current is None:
        from .textures import demo_pair

        return (*demo_pair(), "built-in pair")
    if desired is None or current is None:
        raise VitvsUsageError(
            "give both DESIRED and CURRENT images, or neither for the built-in pair"
        )
    return read_image(desired), read_image(current), None, f"{desired} -> {current}"


def _controller(
    desired: Path | None, d_img, cam, cfg, dm, require_features: bool = True, mask_file=None
):
    """The ViTVS controller of `match` and `rotate`; a desired image without features to
    match on is named by its file (`match` lets it through: it reports 0 pairs), a desired
    mask that covers no patch by the mask's file."""
    from .controllers import ViTVS
    from .errors import NotEnoughFeaturesError

    try:
        return ViTVS(d_img, cam, cfg, desired_mask=dm, require_features=require_features)
    except NotEnoughFeaturesError as e:
        if desired is None:
            raise
        raise NotEnoughFeaturesError(f"{desired}: {e}") from None
    except ShapeError as e:
        if mask_file is None or not str(e).startswith("desired mask"):
            raise
        raise InputFileError(mask_file, str(e)) from None


def _read_masks(desired_mask, current_mask, d_size, c_size):
    from .io import read_mask

    dm = None if desired_mask is None else read_mask(desired_mask, d_size)
    cm = None if current_mask is None else read_mask(current_mask, c_size)
    return dm, cm


def _weights_arg(weights: Path | None) -> str | None:
    """An absolute path (logged, so a run can be traced to its file); 'random' is refused."""
    if weights is None:
        return None
    if str(weights) == "random":
        raise VitvsUsageError(
            "--weights random: random weights are for timing benchmarks only (Python API)"
        )
    return str(weights.resolve())


def warn_unused_options(backbone: str, **given) -> None:
    """A VitvsWarning per option given a non-default value that `backbone` does not use:
    weights, layer and facet mean something to DINOv2 only."""
    if backbone.startswith("dinov2"):
        return
    used_by = {"weights": None, "layer": V.layer, "facet": V.facet}
    for name, value in given.items():
        if name in used_by and value is not None and value != used_by[name]:
            warnings.warn(
                f"--{name} {value} is ignored: backbone {backbone} does not use it "
                "(only dinov2_* backbones do)",
                VitvsWarning,
                stacklevel=2,
            )


def _refine_options(items: list[str] | None, mode: str) -> dict:
    """{key: value} from KEY=VALUE strings; values are JSON (2, 0.5, true, null) or text.
    A VitvsWarning when they are given with refine mode none (nothing uses them)."""
    out: dict = {}
    if items and mode == "none":
        warnings.warn(
            "--refine-option is ignored with --refine none (nothing refines)",
            VitvsWarning,
            stacklevel=2,
        )
    for item in items or []:
        key, sep, text = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key:
            raise VitvsUsageError(f"--refine-option must look like KEY=VALUE, got {item!r}")
        if key == "mode":
            raise VitvsUsageError("--refine-option mode=...: give the mode as --refine MODE")
        try:
            value = json.loads(text)
        except ValueError:
            value = text
        if isinstance(value, float) and not np.isfinite(value):
            raise VitvsUsageError(f"--refine-option {item}: the value must be finite")
        out[key] = value
    return out


# Config fields whose flag has another name; every other field's flag is its name with dashes.
_PARAM_OF_FIELD = {"num_pairs": "pairs", "input_size": "size"}


@contextlib.contextmanager
def _named_as_flags(ctx: typer.Context):
    """A ConfigError about a setting the user gave as a flag names its long flag (`--pairs
    must be ...`, also for `-k`), not the config field (`num_pairs`) or scene key
    (`features.num_pairs:`) that Python callers and TOML files use. Only where the message
    starts with the field or key (after a `protocol NAME: ` that says which rule set refuses
    it), and only for a flag given on the command line: a value from a scene file keeps the
    file's key, a refine option its `refine:`, a message about a field in mid-sentence stays
    as it is."""
    try:
        yield
    except ConfigError as e:
        msg = str(e)
        head = _FIELD_HEAD.match(msg)
        field = head and (head.group("key") or head.group("field"))
        name = head and _PARAM_OF_FIELD.get(field, field)
        for p in ctx.command.params if head else ():
            source = ctx.get_parameter_source(p.name)
            if p.name == name and getattr(source, "name", None) == "COMMANDLINE":
                flag = max((o for o in p.opts if o.startswith("--")), key=len, default=None)
                if (
                    flag
                ):  # "control.gain: must" -> "--gain: must", "num_pairs must" -> "--pairs must"
                    flag = (head.group("rules") or "") + flag + (":" if head.group("key") else "")
                    raise type(e)(flag + msg[head.end() :]) from None
        for prefix, name in _PROSE_HEADS:  # "binning hierarchy beta must ..." -> "--beta: ..."
            if msg.startswith(prefix):
                for p in ctx.command.params:
                    source = ctx.get_parameter_source(p.name)
                    if p.name == name and getattr(source, "name", None) == "COMMANDLINE":
                        flag = max((o for o in p.opts if o.startswith("--")), key=len)
                        raise type(e)(f"{flag}: {msg}") from None
                break
        raise


#: Messages of the library that open with prose, not a field name, and the parameter whose
#: flag they are about (longest prefix first)
_PROSE_HEADS = (
    ("rotation re-check: window", "rotation_recheck_window"),
    ("rotation re-check", "rotation_recheck"),
    ("number of rotation angles", "angles"),
    ("rotation margin", "rotation_margin"),
    ("unsupported patch stride", "stride"),
    ("binning hierarchy beta", "beta"),
)


#: "num_pairs must ..." (a field), "control.gain: must ..." (a scene key), each possibly after
#: "protocol authors: " (the rule set that refuses the value)
_FIELD_HEAD = re.compile(
    r"(?P<rules>protocol [a-z]+: )?"
    r"(?:[a-z_]+\.(?P<key>[a-z][a-z0-9_]*):|(?P<field>[a-z][a-z0-9_]*))(?= )"
)


def _front_end(backbone, size, beta, pairs, cutoff, seed, weights, layer, facet, stride) -> dict:
    """The front-end flags match and rotate share, as ViTVSConfig fields."""
    return dict(
        backbone=backbone,
        input_size=size,
        beta=beta,
        num_pairs=pairs,
        cutoff=cutoff,
        seed=seed,
        weights=weights,
        layer=layer,
        facet=facet,
        stride=stride,
    )


def _rotation_and_refine(ctx: typer.Context) -> dict:
    """The rotation-compensation and refine flags servo-sim and grasp-sim share (read from
    the command's parsed parameters), as config fields."""
    p = ctx.params
    return dict(
        rotation_compensation=p["rotation_compensation"],
        rotation_score=p["rotation_score"],
        rotation_fine=p["rotation_fine"],
        rotation_recheck=p["rotation_recheck"],
        rotation_recheck_window=p["rotation_recheck_window"],
        refine=p["refine"],
        refine_options=_refine_options(p["refine_option"], p["refine"]),
    )


#: servo-sim's parameters that only --method vitvs uses (the others refuse --refine and
#: --rotation-fine outright: those change what a run is)
_VITVS_ONLY = (
    "backbone",
    "size",
    "beta",
    "pairs",
    "cutoff",
    "weights",
    "rotation_score",
    "rotation_recheck_window",
)


def _warn_vitvs_only(ctx: typer.Context, method: str) -> None:
    """One VitvsWarning naming the ViT-VS flags given on the command line with another
    method: they are ignored (and only recorded in config.json)."""
    from .config import SPARSE_METHODS

    only = [n for n in _VITVS_ONLY if not (n == "pairs" and method in SPARSE_METHODS)]
    given = []  # (sift, orb and akaze keep their K best matches: --pairs is theirs too)
    for p in ctx.command.params:
        source = ctx.get_parameter_source(p.name)
        if p.name in only and getattr(source, "name", None) == "COMMANDLINE":
            given.append(max((o for o in p.opts if o.startswith("--")), key=len))
    if given:
        warnings.warn(
            f"{', '.join(given)} {'is' if len(given) == 1 else 'are'} ignored with --method "
            f"{method} (only vitvs uses {'it' if len(given) == 1 else 'them'})",
            VitvsWarning,
            stacklevel=2,
        )


def _warn_unused_refine_options(ctx: typer.Context, refine_mode: str, what: str) -> None:
    """--refine-option given where the resolved mode is none (a sparse backbone, pbvs, dvs)
    without --refine none (that case warns already): nothing uses them."""
    p = ctx.params
    if p["refine_option"] and p["refine"] != "none" and refine_mode == "none":
        warnings.warn(
            f"--refine-option is ignored with {what} (nothing refines)", VitvsWarning, stacklevel=2
        )


def _controller_config(ctx: typer.Context, front_end: dict, **kw):
    kw = {**front_end, **kw}
    given = {k: kw.get(k) for k in ("weights", "layer", "facet")}
    kw["weights"] = _weights_arg(kw.get("weights"))
    with _named_as_flags(ctx):
        cfg = ViTVSConfig(**kw)  # valid first: a warning only for an otherwise good command
    warn_unused_options(cfg.backbone, **given)
    return cfg


def _check_out(path: Path, suffixes: tuple[str, ...], option: str) -> Path:
    if path.suffix.lower() not in suffixes:
        raise VitvsUsageError(f"{option} {path}: expected a file ending in {' or '.join(suffixes)}")
    return path


def _inputs(desired, current, desired_mask, current_mask, weights, **more) -> dict:
    """The input files of `match` / `rotate`, by the name an error gives them."""
    return {
        "desired image": desired,
        "current image": current,
        "--desired-mask": desired_mask,
        "--current-mask": current_mask,
        "--weights": weights,
        **{f"--{k}": v for k, v in more.items()},
    }


def _ground_truth(H, corr, size: int, image_size: tuple[int, int]) -> dict:
    """Pairs against the true map desired -> current pixel (homography H): pixel errors and
    the offset in patches of the S x S input (larger of |du| and |dv|, 14 px patches)."""
    from .textures import project_homography

    d = project_homography(H, corr.desired_px) - corr.current_px
    px = np.linalg.norm(d, axis=1)
    scale = np.array([size / image_size[1], size / image_size[0]])
    off = (np.abs(d * scale) / 14).max(axis=1)
    return {
        "pairs": len(corr),
        "within_one_patch_pairs": int(np.count_nonzero(off <= 1.0)),
        "within_one_patch": float(np.mean(off <= 1.0)),
        "median_patches": float(np.median(off)),
        "median_px": float(np.median(px)),
        "mean_px": float(np.mean(px)),
    }


# match --------------------------------------------------------------------------------------
@app.command()
def match(
    ctx: typer.Context,
    desired: Annotated[
        Path | None, typer.Argument(help="desired image (omit both: built-in pair)")
    ] = None,
    current: Annotated[Path | None, typer.Argument(help="current image")] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="output .npz")] = Path("matches.npz"),
    json_out: Annotated[
        Path | None, typer.Option("--json", help="also write the pairs as JSON")
    ] = None,
    viz: Annotated[Path | None, typer.Option(help="side-by-side PNG with lines")] = None,
    rrd: Rrd = None,
    backbone: Backbone = V.backbone,
    size: Size = V.input_size,
    beta: Beta = V.beta,
    pairs: Pairs = V.num_pairs,
    cutoff: Cutoff = V.cutoff,
    seed: Seed = V.seed,
    weights: Weights = None,
    layer: Layer = V.layer,
    facet: Facet = V.facet,
    stride: Stride = V.stride,
    desired_mask: DesiredMask = None,
    current_mask: CurrentMask = None,
    depth: Annotated[
        Path | None, typer.Option(help="current depth: 16-bit PNG (mm) or .npy (m)")
    ] = None,
    intrinsics: Annotated[
        Path | None, typer.Option(help="JSON with fx, fy, cx, cy, width, height")
    ] = None,
    gain: Annotated[float, typer.Option(help="IBVS gain lambda (with --depth)")] = V.gain,
    refine: Refine = V.refine,
    refine_option: RefineOption = None,
) -> None:
    """Correspondences between a DESIRED and a CURRENT image (and the IBVS twist with --depth).

    On the built-in pair (no images given) the pairs are compared with its known homography:
    the share within one patch and the median pixel error, of the refined and the coarse pairs.
    """
    from .camera import Intrinsics
    from .io import dumps, read_depth, write_image, write_json, write_npz

    _check_out(out, (".npz",), "--out")
    if json_out is not None:
        _check_out(json_out, (".json",), "--json")
    if viz is not None:
        _check_out(viz, (".png", ".jpg", ".jpeg"), "--viz")
    if rrd is not None:
        _check_out(rrd, (".rrd",), "--rrd")
    if (depth is None) != (intrinsics is None):
        raise VitvsUsageError("--depth and --intrinsics go together")
    refuse_overwriting(
        {"--out": out, "--json": json_out, "--viz": viz, "--rrd": rrd},
        _inputs(
            desired,
            current,
            desired_mask,
            current_mask,
            weights,
            depth=depth,
            intrinsics=intrinsics,
        ),
    )
    d_img, c_img, H, label = _load_pair(desired, current)
    dm, cm = _read_masks(desired_mask, current_mask, d_img.shape[:2], c_img.shape[:2])
    K = None
    if intrinsics is not None:
        K = Intrinsics.from_json(intrinsics)
        for name, im in (("desired", d_img), ("current", c_img)):
            if im.shape[:2] != K.size:
                raise VitvsUsageError(
                    f"{intrinsics}: says {K.width}x{K.height}, the {name} image is "
                    f"{im.shape[1]}x{im.shape[0]}"
                )
        depth_m = read_depth(depth, c_img.shape[:2])
    cfg = _controller_config(
        ctx,
        _front_end(backbone, size, beta, pairs, cutoff, seed, weights, layer, facet, stride),
        gain=gain,
        refine=refine,
        refine_options=_refine_options(refine_option, refine),
    )
    _warn_unused_refine_options(ctx, cfg.refine_mode, f"--backbone {backbone}")
    # Matching alone needs no calibration; a unit camera of the desired image's size will do.
    cam = K or Intrinsics(1.0, 1.0, 0.0, 0.0, d_img.shape[1], d_img.shape[0])
    vs = _controller(desired, d_img, cam, cfg, dm, require_features=False, mask_file=desired_mask)
    t0 = time.perf_counter()
    ref = vs.match_refined(c_img, cm)
    match_ms = 1000.0 * (time.perf_counter() - t0)
    corr = ref.correspondences
    result = {
        "desired_px": corr.desired_px,
        "current_px": corr.current_px,
        "similarity": corr.similarity,
    }
    if ref.coarse is not corr:  # refined: the coarse pairs too
        result.update(
            coarse_desired_px=ref.coarse.desired_px,
            coarse_current_px=ref.coarse.current_px,
            coarse_similarity=ref.coarse.similarity,
        )
    summary = {
        "version": __version__,
        "input": label,
        "pixel_convention": "(u, v) = (column, row), (0, 0) = centre of the top-left pixel",
        "config": vs.describe_config(),
        "pairs": len(corr),
        "candidates": corr.candidates,
        "mean_similarity": corr.mean_similarity if len(corr) else None,
        "refine": {
            "mode": cfg.refine_mode,
            "status": ref.status,
            "coarse_pairs": len(ref.coarse),
            "coarse_error_patches": finite_or_none(ref.coarse_error),
            "fine_pairs": ref.n_fine,
        },
        "time_ms": {"match": match_ms, **{k: 1000.0 * v for k, v in ref.timings.items()}},
    }
    if H is not None and len(corr):
        summary["ground_truth"] = _ground_truth(H, corr, size, c_img.shape[:2])
        if ref.coarse is not corr:
            summary["ground_truth_coarse"] = _ground_truth(H, ref.coarse, size, c_img.shape[:2])
        gt = summary["ground_truth"]
        summary["ground_truth_error_patches"] = {  # as before issue 11
            "median": gt["median_patches"],
            "within_one_patch": gt["within_one_patch"],
        }
    if K is not None:
        from .ibvs import EmaFilter, ibvs_step

        step = ibvs_step(corr.desired_px, corr.current_px, depth_m, K, cfg.ibvs, EmaFilter(1.0))
        # no twist was computed when the step failed: NaN / null, never a zero that reads
        # like "stop"
        twist = step.twist if step.ok else np.full(6, np.nan)
        result.update(twist=twist, error=step.error, used=step.used)
        summary.update(
            ibvs_ok=step.ok,
            ibvs_status=step.status,
            twist=step.twist.tolist() if step.ok else None,
            error_norm=step.error_norm if step.ok else None,
            points_used=step.n_used,
        )
    writers = [(out, lambda: write_npz(out, **result, config=np.array(dumps(summary))))]
    if json_out is not None:
        # the summary's twist (null when none was computed) stands for the array's
        doc = {**summary, **{k: np.asarray(v).tolist() for k, v in result.items() if k != "twist"}}
        writers.append((json_out, lambda: write_json(json_out, doc)))
    if viz is not None:
        from .viz import draw_matches

        writers.append((viz, lambda: write_image(viz, draw_matches(d_img, c_img, corr))))
    if rrd is not None:
        from .record import record_match

        text = dumps(summary, indent=2)
        writers.append((rrd, lambda: record_match(rrd, d_img, c_img, corr, text)))
    written = _write_all(writers)
    if ref.coarse is not corr:  # refined: of how many coarse pairs, drawn from how many
        msg = (
            f"{len(corr)} pairs (refined from {len(ref.coarse)} coarse pairs of "
            f"{ref.coarse.candidates} candidates)"
        )
    else:
        msg = f"{len(corr)} pairs ({corr.candidates} candidates)"
    if len(corr):
        msg += f", mean similarity {corr.mean_similarity:.3f}"
    if cfg.refine_mode != "none":
        msg += f"; refine {cfg.refine_mode}: {ref.status}"
    if "ground_truth" in summary:
        g = summary["ground_truth"]
        msg += (
            f"; vs ground truth: {g['within_one_patch_pairs']}/{g['pairs']} within one patch, "
            f"median error {g['median_px']:.2f} px"
        )
        if "ground_truth_coarse" in summary:
            c = summary["ground_truth_coarse"]
            msg += f" (coarse: {c['within_one_patch_pairs']}/{c['pairs']}, {c['median_px']:.2f} px)"
    if K is not None:
        msg += (
            f"; twist {np.array2string(np.asarray(summary['twist']), precision=4)}"
            if summary["ibvs_ok"]
            else f"; IBVS: {summary['ibvs_status']} ({summary['points_used']} of {len(corr)} "
            f"pairs with a valid depth in {depth}; no twist)"
        )
    typer.echo(f"{label}: {msg}")
    if not len(corr):
        typer.echo(
            "vitvs: warning: no pairs: no patch of the current image is a best buddy of one of "
            "the desired image (featureless images, no overlap, or masks that leave nothing)",
            err=True,
        )
    for p in written:
        typer.echo(f"wrote {p}")


# rotate -------------------------------------------------------------------------------------
@app.command()
def rotate(
    ctx: typer.Context,
    desired: Annotated[
        Path | None, typer.Argument(help="desired image (omit both: built-in pair)")
    ] = None,
    current: Annotated[Path | None, typer.Argument(help="current image")] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="output JSON")] = Path("rotation.json"),
    rrd: Rrd = None,
    angles: Annotated[
        int, typer.Option(help="number of equally spaced candidate angles")
    ] = V.rotation_angles,
    backbone: Backbone = V.backbone,
    size: Size = V.input_size,
    beta: Beta = V.beta,
    pairs: Pairs = V.num_pairs,
    cutoff: Cutoff = V.cutoff,
    seed: Seed = V.seed,
    weights: Weights = None,
    layer: Layer = V.layer,
    facet: Facet = V.facet,
    stride: Stride = V.stride,
    desired_mask: DesiredMask = None,
    current_mask: CurrentMask = None,
    rotation_score: RotationScore = V.rotation_score,
    rotation_margin: Annotated[
        float | None,
        typer.Option(
            help="relative margin (best - second) / best below which 8 angles are tried "
            "(default: the score's own, paper 0, buddies 0.15, geometric 0.25)"
        ),
    ] = V.rotation_margin,
    rotation_pairs: Annotated[
        int, typer.Option(help="K of the paper score (0 = --pairs; 48 as the authors score)")
    ] = V.rotation_pairs,
    rotation_keep_size: Annotated[
        bool | None,
        typer.Option(
            help="quarter turns keep the image size instead of swapping W and H "
            "(default: the score's own, kept for paper, swapped for buddies / geometric)"
        ),
    ] = V.rotation_keep_size,
    rotation_fine: RotationFine = V.rotation_fine,
) -> None:
    """Which in-plane rotation (0, 90, 180, -90 deg) of CURRENT best matches DESIRED.

    The JSON has per candidate angle its score, pair count and margin, and with the fine roll
    (the default on a dense backbone) the residual rotation fitted to the winner's pairs
    ("fine") and the rotation to apply ("roll_deg"). When the candidates cannot be told apart
    (a featureless image) nothing is written and the exit code is 1.
    """
    from .camera import Intrinsics
    from .io import write_json
    from .rotation import RotationUndecidedError, rotate_image

    _check_out(out, (".json",), "--out")
    if rrd is not None:
        _check_out(rrd, (".rrd",), "--rrd")
    refuse_overwriting(
        {"--out": out, "--rrd": rrd}, _inputs(desired, current, desired_mask, current_mask, weights)
    )
    d_img, c_img, _, label = _load_pair(desired, current)
    dm, cm = _read_masks(desired_mask, current_mask, d_img.shape[:2], c_img.shape[:2])
    cfg = _controller_config(
        ctx,
        _front_end(backbone, size, beta, pairs, cutoff, seed, weights, layer, facet, stride),
        rotation_angles=angles,
        rotation_score=rotation_score,
        rotation_margin=rotation_margin,
        rotation_pairs=rotation_pairs,
        rotation_keep_size=rotation_keep_size,
        rotation_fine=rotation_fine,
    )
    cam = Intrinsics(1.0, 1.0, 0.0, 0.0, d_img.shape[1], d_img.shape[0])
    vs = _controller(desired, d_img, cam, cfg, dm, mask_file=desired_mask)
    res = vs.compensate_rotation(c_img, cm)
    if not res.decided:
        pairs = ", ".join(f"{a:g}: {n}" for a, n in res.pairs.items())
        raise RotationUndecidedError(f"{label}: {res.status} (pairs per angle {pairs})")
    doc = {
        "version": __version__,
        "input": label,
        "convention": "angle_deg: counter-clockwise rotation (as displayed) of the current "
        "image that best aligns it with the desired one = camera roll about +z (optical axis)",
        "config": vs.describe_config(),
        **res.to_dict(),
    }
    writers = [(out, lambda: write_json(out, doc))]
    if rrd is not None:
        from .record import record_rotation

        keep = cfg.rotation.keep_quarter_turn_size
        rotated = {a: rotate_image(c_img, a, border=128, keep_size=keep) for a in res.scores}
        writers.append((rrd, lambda: record_rotation(rrd, d_img, rotated, res)))
    written = _write_all(writers)
    cands = ", ".join(
        f"{a:g}: {c.score:.3f}/{c.pairs}" if math.isfinite(c.score) else f"{a:g}: -/{c.pairs}"
        for a, c in res.candidates.items()
    )
    note = "; margin rule fired, 8 angles tried" if res.recheck else ""
    rivals = sum(math.isfinite(c.score) for c in res.candidates.values()) - 1
    margin = f"margin {res.margin:.3f}" + ("" if rivals > 0 else ", no other angle scored")
    fine = ""
    if res.fine is not None:
        f = res.fine
        views = sum(st["score"] is not None for st in f["steps"])
        fine = (
            f"; fine roll {res.roll_deg:.1f} deg ({f['residual_deg']:+.1f}, {views} views matched)"
            if f["kept"]
            else f"; fine roll: none kept ({views} views matched, none scored higher)"
        )
    typer.echo(
        f"{label}: best rotation {res.angle_deg:g} deg, {res.score} score "
        f"(score/pairs {cands}; {margin}{note}){fine}"
    )
    for p in written:
        typer.echo(f"wrote {p}")


# servo-sim ----------------------------------------------------------------------------------
@app.command("servo-sim")
def servo_sim(
    ctx: typer.Context,
    out: Annotated[Path, typer.Option("--out", "-o", help="run directory")] = Path("runs/servo"),
    method: Annotated[str, typer.Option(help="vitvs, sift, orb, akaze, dvs or pbvs")] = S.method,
    backbone: Backbone = V.backbone,
    poses: Annotated[int, typer.Option(help="first N of the paper's 500 initial poses")] = 500,
    pose_seed: Annotated[
        int, typer.Option(help="seed of the pose set (41 = the paper's)")
    ] = S.pose_seed,
    perturb: Annotated[
        str | None,
        typer.Option(
            help="perturb the poster: authors (uint8 wrap) or clipped; --protocol authors: "
            "the authors' texture stream (texture i for pose i - 1), strict: a seed per run"
        ),
    ] = None,
    protocol: Annotated[
        str,
        typer.Option(
            help="authors (the authors' stop rules, controller options, texture stream for "
            "--perturb, rotation compensation by camera roll) or strict (servo-sim's own rules)"
        ),
    ] = S.protocol,
    texture_filter: Annotated[
        str, typer.Option(help="poster texture lookups: bilinear or mipmap")
    ] = S.texture_filter,
    rotation_compensation: Annotated[
        bool, typer.Option(help="vitvs: initial rotation compensation")
    ] = S.rotation_compensation,
    rotation_score: RotationScore = V.rotation_score,
    rotation_fine: RotationFine = V.rotation_fine,
    rotation_recheck: RotationRecheck = V.rotation_recheck,
    rotation_recheck_window: RotationRecheckWindow = V.rotation_recheck_window,
    refine: Refine = V.refine,
    refine_option: RefineOption = None,
    scene: Annotated[
        Path | None, typer.Option(help="scene file (default: assets/scenes/poster.toml)")
    ] = None,
    poster: Annotated[Path | None, typer.Option(help="poster image (overrides the scene)")] = None,
    size: Size = V.input_size,
    beta: Beta = V.beta,
    pairs: Pairs = V.num_pairs,
    cutoff: Cutoff = V.cutoff,
    seed: Annotated[int, typer.Option(help="seed of pair selection and perturbations")] = V.seed,
    weights: Weights = None,
    gain: Annotated[float, typer.Option(help="control gain lambda")] = V.gain,
    alpha: Annotated[float, typer.Option(help="EMA weight of the new velocity")] = V.alpha,
    max_velocity: Annotated[float, typer.Option(help="velocity clamp")] = V.max_velocity,
    dvs_gain: Annotated[
        float, typer.Option(help="gain of the photometric (dvs) method")
    ] = S.dvs_gain,
    dt: Annotated[float, typer.Option(help="time step: the camera moves by exp(v dt)")] = S.dt,
    max_iterations: Annotated[int, typer.Option(help="iteration limit per run")] = S.max_iterations,
    settle_velocity: Annotated[
        float, typer.Option(help="strict: settled below this twist norm")
    ] = S.settle_velocity,
    settle_window: Annotated[
        int, typer.Option(help="strict: ... for this many iterations")
    ] = S.settle_window,
    ape_reference: Annotated[
        str | None,
        typer.Option(
            help="ruler of APE and length ratio: authors (their eval scripts), pbvs (the ideal "
            "PBVS run) or line (default: the protocol's: authors / strict -> pbvs)"
        ),
    ] = S.ape_reference,
    record: Annotated[
        str, typer.Option(help="an .rrd per run: all, failed, none or N (the first N)")
    ] = "failed",
    record_every: Annotated[
        int, typer.Option(help="recordings: log every K-th step (the last always)")
    ] = 1,
    workers: Annotated[int, typer.Option(help="worker processes (one thread each)")] = 1,
    shard: Annotated[str | None, typer.Option(help="i/n: this job's deterministic share")] = None,
    overwrite: Annotated[bool, typer.Option(help="redo runs already in --out")] = False,
    progress: Annotated[bool, typer.Option(help="show a progress bar")] = True,
) -> None:
    """The planar-poster servoing benchmark of the paper: one run per initial pose."""
    from .sim.scene import DEFAULT_SCENE_FILE, load_scene
    from .sim.servo_run import run_benchmark
    from .summary import format_table, summarize, wrong_turns

    sc = load_scene(scene if scene is not None else DEFAULT_SCENE_FILE)
    if poster is not None:
        from .io import read_image

        read_image(poster)  # fail early, naming the file
        sc = sc.with_overrides(poster_image=poster.resolve())
    with _named_as_flags(ctx):
        cfg = ServoConfig(
            method=method,
            backbone=backbone,
            weights=_weights_arg(weights),
            **_rotation_and_refine(ctx),
            input_size=size,
            beta=beta,
            num_pairs=pairs,
            cutoff=cutoff,
            gain=gain,
            alpha=alpha,
            max_velocity=max_velocity,
            dvs_gain=dvs_gain,
            dt=dt,
            max_iterations=max_iterations,
            settle_velocity=settle_velocity,
            settle_window=settle_window,
            perturb=perturb,
            seed=seed,
            pose_seed=pose_seed,
            ape_reference=ape_reference,
            protocol=protocol,
            texture_filter=texture_filter,
        )
    why = "--method vitvs with rotation compensation"
    _check_recheck(rotation_recheck, cfg.compensates_rotation, why)
    if method == "vitvs":
        warn_unused_options(backbone, weights=weights)
    else:
        _warn_vitvs_only(ctx, method)
    mode, what = cfg.controller.refine_mode, f"--backbone {backbone}"
    if method != "vitvs":
        mode, what = "none", f"--method {method}"
    _warn_unused_refine_options(ctx, mode, what)
    if method != "dvs" and dvs_gain != S.dvs_gain:
        warnings.warn(
            f"--dvs-gain is ignored with --method {method} (only dvs uses it)",
            VitvsWarning,
            stacklevel=1,
        )
    records, skipped, notes = run_benchmark(
        out,
        sc,
        cfg,
        poses,
        workers,
        shard,
        record,
        overwrite,
        progress and sys.stderr.isatty(),
        record_every,
    )
    for n in notes:
        typer.echo(f"vitvs: warning: {n}", err=True)
    if skipped:
        typer.echo(f"skipped {skipped} run(s) already in {out} (--overwrite to redo)")
    typer.echo(format_table({cfg.label: summarize(records)}))
    turns = wrong_turns(records)
    if turns is not None:
        older = (
            f"; {turns.unjudged} older run record(s) lack the true roll and are not counted"
            if turns.unjudged
            else ""
        )
        parts = []
        if turns.judged:
            parts.append(
                f"not the nearest quarter turn to the true roll in {turns.wrong} of "
                f"{turns.judged} runs ({turns.converged} of those converged){older}"
            )
        if turns.undecided:
            parts.append(f"no decision (no roll) in {turns.undecided} run(s), not judged")
        typer.echo("rotation compensation: " + "; ".join(parts))
    typer.echo(f"wrote {out}")


def _resolution(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise VitvsUsageError(f"--resolution must look like WIDTHxHEIGHT, got {text!r}") from None
    from .sim.scene import CAMERA_SIDES

    lo, hi = CAMERA_SIDES
    if not (lo <= w <= hi and lo <= h <= hi):
        raise VitvsUsageError(f"--resolution {text}: width and height must be in {lo}..{hi}")
    return w, h


def _names(text: str | None, option: str) -> list[str] | None:
    if text is None:
        return None
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:  # "" or "," would otherwise mean "all"
        raise VitvsUsageError(f"{option}: no names given ({text!r}); leave it out for all")
    return names


@app.command("grasp-sim")
def grasp_sim(
    ctx: typer.Context,
    task: Annotated[
        str, typer.Option(help="grasp (mug, car, shoe) or box (box lifting)")
    ] = "grasp",
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="run directory (default runs/<task>)")
    ] = None,
    scene: Annotated[
        Path | None, typer.Option(help="scene file (default assets/scenes/<task>.toml)")
    ] = None,
    backbone: Backbone = V.backbone,
    weights: Weights = None,
    mask: Annotated[
        str,
        typer.Option(
            help="depth (table plane removed from the depth image; the default), segmentation "
            "(the simulator's perfect masks: an upper bound standing in for SAM) or none"
        ),
    ] = G.mask,
    rotation_compensation: Annotated[
        bool, typer.Option(help="initial rotation compensation")
    ] = G.rotation_compensation,
    rotation_score: RotationScore = V.rotation_score,
    rotation_fine: RotationFine = V.rotation_fine,
    rotation_recheck: RotationRecheck = V.rotation_recheck,
    rotation_recheck_window: RotationRecheckWindow = V.rotation_recheck_window,
    refine: Refine = V.refine,
    refine_option: RefineOption = None,
    trials: Annotated[
        int | None, typer.Option(help="trials per instance (default: the scene's)")
    ] = None,
    categories: Annotated[
        str | None, typer.Option(help="comma-separated categories (default: all)")
    ] = None,
    instances: Annotated[
        str | None, typer.Option(help="comma-separated instances (default: all)")
    ] = None,
    resolution: Annotated[
        str | None, typer.Option(help="camera WIDTHxHEIGHT, same field of view (scene: 320x240)")
    ] = None,
    size: Annotated[int | None, typer.Option("--size", help="network input (scene: 224)")] = None,
    beta: Annotated[int | None, typer.Option("--beta", help="feature binning (scene: 2)")] = None,
    pairs: Annotated[int | None, typer.Option("--pairs", "-k", help="K (scene: 24)")] = None,
    gain: Annotated[float | None, typer.Option(help="lambda in 1/s (scene: 0.6)")] = None,
    max_iterations: Annotated[int | None, typer.Option(help="servo steps (scene's)")] = None,
    renderer: Annotated[str, typer.Option(help="auto (EGL if it loads), egl or tiny")] = G.renderer,
    seed: Annotated[int, typer.Option(help="seed of placements, base offsets and pairs")] = V.seed,
    record: Annotated[
        str, typer.Option(help="an .rrd per trial: all, failed, none or N (trial ids < N)")
    ] = "failed",
    record_every: Annotated[
        int, typer.Option(help="log every K-th servo step to the .rrd (not compared on resume)")
    ] = 1,
    workers: Annotated[int, typer.Option(help="worker processes (one thread each)")] = 1,
    threads: Annotated[
        int, typer.Option(help="torch/OpenCV threads with --workers 1 (more help DINOv2)")
    ] = 1,
    shard: Annotated[str | None, typer.Option(help="i/n: this job's deterministic share")] = None,
    overwrite: Annotated[bool, typer.Option(help="redo trials already in --out")] = False,
    progress: Annotated[bool, typer.Option(help="show a progress bar")] = True,
) -> None:
    """Category-level grasping and box lifting with an eye-in-hand camera in pybullet."""
    from .sim.grasp.run import format_table, run_trials
    from .sim.grasp.scene import TASKS, default_scene, load_grasp_scene

    if task not in TASKS:
        raise VitvsUsageError(f"--task must be grasp or box, got {task!r}")
    sc = load_grasp_scene(scene) if scene is not None else default_scene(task)
    task_given = getattr(ctx.get_parameter_source("task"), "name", None) == "COMMANDLINE"
    if task_given and sc.kind != task:
        raise VitvsUsageError(f"--task {task}: the scene {scene} is a {sc.kind} scene")
    res = _resolution(resolution)
    if res is not None:
        sc = sc.with_resolution(*res)
    with _named_as_flags(ctx):
        feats = {"input_size": size, "beta": beta, "num_pairs": pairs}
        sc = sc.with_overrides("features", **{k: v for k, v in feats.items() if v is not None})
        ctl = {"gain": gain, "max_iterations": max_iterations}
        sc = sc.with_overrides("control", **{k: v for k, v in ctl.items() if v is not None})
        recipe = sc  # what a run directory compares: not the selection or the repeat counts
        if trials == 0:
            raise VitvsUsageError("--trials 0: no trials to run (give 1 or more per instance)")
        if trials is not None:
            sc = sc.with_trials(trials)
        sc = sc.select(_names(categories, "--categories"), _names(instances, "--instances"))
        cfg = GraspConfig.for_scene(
            sc,
            backbone=backbone,
            weights=_weights_arg(weights),
            mask=mask,
            **_rotation_and_refine(ctx),
            renderer=renderer,
            seed=seed,
        )
    _check_recheck(rotation_recheck, rotation_compensation, "rotation compensation")
    warn_unused_options(backbone, weights=weights)
    _warn_unused_refine_options(ctx, cfg.controller.refine_mode, f"--backbone {backbone}")
    out = Path("runs") / sc.kind if out is None else out
    records, skipped, notes = run_trials(
        out,
        sc,
        cfg,
        workers,
        shard,
        record,
        overwrite,
        progress and sys.stderr.isatty(),
        threads,
        recipe=recipe,
        record_every=record_every,
    )
    for n in notes:
        typer.echo(f"vitvs: warning: {n}", err=True)
    used = json.loads((out / "config.json").read_text()).get("controller", {})
    typer.echo(f"renderer: {used.get('renderer_note', '?')}; backbone: {backbone}")
    if skipped:
        typer.echo(f"skipped {skipped} trial(s) already in {out} (--overwrite to redo)")
    typer.echo(format_table(records))
    typer.echo(f"wrote {out}")


@app.command()
def report(
    run_dirs: Annotated[
        list[Path],
        typer.Argument(
            help="servo-sim run directories, trials*.jsonl / frame_rate*.jsonl logs, or "
            "folders holding them (searched recursively)",
            metavar="RUN_DIR...",
            show_default=False,
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="output directory")] = Path("report"),
    with_paper: Annotated[
        bool, typer.Option(help="append the paper's published Table I and II figures (quoted)")
    ] = False,
    trajectories: Annotated[
        int, typer.Option(help="runs per configuration drawn in the trajectory plots")
    ] = 5,
) -> None:
    """The paper's tables and plots from run logs (reads files only; never re-runs anything)."""
    from .report import write_report

    res = write_report(run_dirs, out, with_paper=with_paper, sample=trajectories)
    for w in res.warnings:
        typer.echo(f"vitvs: warning: {w}", err=True)
    for p in res.written:
        typer.echo(f"wrote {p}")


# weights ------------------------------------------------------------------------------------
@weights_app.command("download")
def weights_download(
    model: Annotated[str, typer.Argument(help="e.g. dinov2_vits14")] = "dinov2_vits14",
    dest: Annotated[
        Path | None, typer.Option(help="directory (default: the torch hub cache)")
    ] = None,
) -> None:
    """Download the official DINOv2 checkpoint (needs network access)."""
    from .features.weights import download_weights

    typer.echo(f"wrote {download_weights(model, dest)}")


@weights_app.command("where")
def weights_where(
    model: Annotated[str, typer.Argument(help="e.g. dinov2_vits14")] = "dinov2_vits14",
) -> None:
    """Where vitvs looks for the weights of MODEL, and whether they are there."""
    from .features.weights import search_locations

    for p in search_locations(model):
        typer.echo(f"{'found  ' if Path(p).exists() else 'missing'} {p}")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"vitvs {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="print the version")
    ] = False,
) -> None:
    """Visual servoing with pretrained Vision Transformer features (ViT-VS)."""


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """warnings.showwarning: a VitvsWarning is one `vitvs: warning:` line."""
    if issubclass(category, VitvsWarning):
        print(f"vitvs: warning: {message}", file=sys.stderr)
    else:
        _default_showwarning(message, category, filename, lineno, file, line)


_default_showwarning = warnings.showwarning


def _invoke(argv: list[str] | None) -> None:
    """Run the command line without typer's/click's own handling of errors (which, outside
    standalone mode, turns Ctrl-C into a returned 130 and an Exit into a return value), so
    that main() sees every exception itself."""
    cmd = typer.main.get_command(app)
    args = sys.argv[1:] if argv is None else list(argv)
    _refuse_empty_arguments(args)
    with cmd.make_context("vitvs", args) as ctx:
        cmd.invoke(ctx)


def _refuse_empty_arguments(args: list[str]) -> None:
    """An empty argument is a mistake (`-o "$OUT"` with OUT unset): as a path it would mean the
    current directory, so `servo-sim -o ""` or `report -o ""` would write there. No option of
    vitvs takes an empty value."""
    for i, a in enumerate(args):
        if a == "":
            after = i > 0 and args[i - 1].startswith("-")
            where = f"{args[i - 1]} has an empty value" if after else "an empty argument"
            where += "" if after or i == 0 else f" after {args[i - 1]}"
        elif a.startswith("--") and a.endswith("=") and a.count("=") == 1:
            where = f"{a[:-1]} has an empty value"
        else:
            continue
        raise VitvsUsageError(f"{where}; an unset shell variable?")


class Terminated(KeyboardInterrupt):
    """SIGTERM (a batch scheduler's time limit, `kill`): unwinds like Ctrl-C, so a worker pool
    is stopped and every finished run kept, but exits 143."""


def _terminate(signum, frame) -> None:
    raise Terminated


def _interrupted(e: BaseException | None = None) -> None:
    if isinstance(e, Terminated):
        print("vitvs: terminated (finished work is kept)", file=sys.stderr)
        sys.exit(143)
    print("vitvs: interrupted (finished work is kept)", file=sys.stderr)
    sys.exit(130)


def main(argv: list[str] | None = None) -> None:
    """Entry point: runs the app and turns every expected error into one line and an exit code.

    0 done; 1 runtime error; 2 usage error (bad options, input or output files); 130 Ctrl-C
    (SIGINT), 143 SIGTERM: one line, and what was finished is kept (each output is written
    atomically; run directories keep every finished run).
    """
    warnings.showwarning = _show_warning
    try:
        previous = signal.signal(signal.SIGTERM, _terminate)
    except ValueError:  # not the main thread: signals stay as they are
        previous = None
    try:
        _invoke(argv)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except typer.Abort as e:
        _interrupted(e.__cause__)
    except typer.TyperException as e:  # click's usage errors (typer vendors click)
        if type(e).__name__ == "NoArgsIsHelpError":  # bare `vitvs`: show the help
            print(e.format_message())
            sys.exit(2)
        ctx = getattr(e, "ctx", None)
        hint = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
        message = e.format_message() if hasattr(e, "format_message") else str(e)
        print(f"vitvs: error: {message}{hint}", file=sys.stderr)
        sys.exit(getattr(e, "exit_code", 2))
    except VitvsError as e:
        print(f"vitvs: error: {e}", file=sys.stderr)
        sys.exit(e.exit_code)
    except KeyboardInterrupt as e:
        _interrupted(e)
    except OSError as e:  # an output path that cannot be written (exists as a folder, no access)
        where = f"{e.filename}: " if e.filename else ""
        print(f"vitvs: error: {where}{e.strerror or e}", file=sys.stderr)
        sys.exit(2)
    finally:
        warnings.showwarning = _default_showwarning
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    sys.exit(0)


__all__ = ["app", "main", "ConfigError"]

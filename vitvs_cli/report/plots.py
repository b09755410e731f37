"""Plots of `vitvs report` (matplotlib, Agg, no pyplot state): one function per PNG.

Each `plot_*` draws into a fresh Figure and writes it atomically to `path`, returning `path`.
"""

from __future__ import annotations

import math
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np

from ..config import is_finite_number
from ..io import atomic_path
from ..summary import wilson_interval
from .inputs import ServoGroup, alpha_families  # noqa: F401 - alpha_families re-exported
from .paper import PAPER_TABLE1, SECTIONS, paper_match
from .tables import _fps, starts_key


def _figure(w: float, h: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100, bbox_inches="tight")  # long labels stay in
    return path


def _colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


def plot_convergence(groups: list[ServoGroup], summaries: dict, with_paper: bool, path: Path):
    items = []
    for g in groups:
        s = summaries[g.label]
        ci = wilson_interval(s["converged"], s["runs"])
        items.append((f"{g.label} (n={s['runs']})", 100 * s["convergence_rate"], False, ci))
    if with_paper:
        items += [
            (r.label, r.cell("convergence_pct")[0], True, None)
            for r in PAPER_TABLE1
            if r.cell("convergence_pct") is not None
        ]
    # the labels take their own width (about 0.055 in a character at 8 pt): the bars keep 5 in
    longest = max((len(item[0]) for item in items), default=0)
    fig = _figure(max(9.0, 5.5 + 0.055 * longest), 1.6 + 0.38 * len(items))
    ax = fig.add_subplot()
    y = np.arange(len(items))[::-1]
    for yi, (_, v, quoted, ci) in zip(y, items, strict=True):
        ax.barh(
            yi,
            v,
            color="0.75" if quoted else "tab:blue",
            hatch="//" if quoted else None,
            edgecolor="0.3",
        )
        right = v
        if ci is not None and np.isfinite(ci[0]):
            lo, hi = 100 * ci[0], 100 * ci[1]
            err = [[max(0.0, v - lo)], [max(0.0, hi - v)]]  # never below 0 by rounding
            ax.errorbar(v, yi, xerr=err, fmt="none", ecolor="0.15", capsize=3)
            right = hi
        ax.text(min(right, 100) + 2, yi, f"{v:.1f}%", va="center", fontsize=8)  # past the cap
    ax.set_yticks(y, [item[0] for item in items], fontsize=8)
    ax.set_xlim(0, 112)
    ax.set_xlabel("converged runs (%)")
    ax.set_title("Convergence rate per configuration (planar-poster benchmark)")
    from matplotlib.patches import Patch

    handles = [
        Patch(
            facecolor="tab:blue",
            edgecolor="0.3",
            label="measured (these logs; whiskers: 95% Wilson interval of the rate)",
        )
    ]
    if with_paper:
        handles.append(
            Patch(
                facecolor="0.75",
                hatch="//",
                edgecolor="0.3",
                label="paper, quoted (Scherl et al. 2025)",
            )
        )
    fig.legend(handles=handles, loc="outside lower center", ncols=2, fontsize=8)
    return _save(fig, path)


def plot_end_errors(groups: list[ServoGroup], path: Path):
    labels = []
    for g in groups:
        n = sum(bool(r["converged"]) for r in g.records)
        labels.append(f"{g.label} (n={n})")
    # the labels take their own width (about 0.055 in a character at 8 pt): the panels keep 8 in
    longest = max((len(lab) for lab in labels), default=0)
    fig = _figure(max(11.0, 8.0 + 0.055 * longest), 2.2 + 0.4 * len(groups))
    axes = fig.subplots(1, 2, sharey=True)
    for ax, key, unit in ((axes[0], "end_error_mm", "mm"), (axes[1], "end_error_deg", "deg")):
        data = []
        for g in groups:
            xs = [float(r[key]) for r in g.records if r["converged"] and is_finite_number(r[key])]
            data.append([x for x in xs if x > 0] or [np.nan])
        pos = np.arange(len(groups))[::-1] + 1
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ax.boxplot(
                data,
                positions=pos,
                orientation="horizontal",
                widths=0.6,
                tick_labels=labels,
                flierprops={"markersize": 3},
            )
        ax.set_xscale("log")
        xs = [x for d in data for x in d if np.isfinite(x)]
        wide = bool(xs) and max(xs) / min(xs) > 10**2.5  # 1-2-5 ticks would run into each other
        _plain_log_ticks(ax.xaxis, subs=(1.0,) if wide else (1.0, 2.0, 5.0))
        ax.set_xlabel(f"end error ({unit}), log scale")
        ax.set_title(f"{'Translation' if unit == 'mm' else 'Rotation'} end error")
        ax.grid(True, axis="x", which="both", alpha=0.3)
    axes[0].tick_params(axis="y", labelsize=8)
    fig.suptitle(
        "End-error distributions over converged runs (box: quartiles, whiskers: "
        "1.5 IQR, dots: outliers)"
    )
    return _save(fig, path)


def _plain_log_ticks(axis, subs=(1.0, 2.0, 5.0)) -> None:
    """Log axis ticks as plain numbers (0.5, 1, 2) instead of 5 x 10^-1."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    axis.set_major_locator(LogLocator(base=10, subs=subs))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


#: the arrays of a trajectory file the plots read: name -> (shape with -1 for any length,
#: whether that length may be 0)
_TRAJ_SHAPES = {
    "poses": ((-1, 4, 4), False),
    "T_world_goal": ((4, 4), False),
    "pbvs_poses": ((-1, 4, 4), False),
    "feature_error": ((-1,), True),
}


def _check_trajectory(tr: dict) -> None:
    """ValueError unless each array has its shape, real numbers and (poses) finite values."""
    for k, v in tr.items():
        shape, empty_ok = _TRAJ_SHAPES[k]
        ok_shape = v.ndim == len(shape) and all(
            want == -1 or got == want for got, want in zip(v.shape, shape, strict=True)
        )
        if not ok_shape or (not empty_ok and v.size == 0):
            raise ValueError(f"{k} has shape {v.shape}, expected {shape} (-1: any length)")
        if not (np.issubdtype(v.dtype, np.floating) or np.issubdtype(v.dtype, np.integer)):
            raise ValueError(f"{k} holds {v.dtype}, not numbers")
        if k != "feature_error" and not np.isfinite(v).all():
            raise ValueError(f"{k} has non-finite values")


class _TrajCache:
    """traj/run_<id>.npz of a record, loaded once; None when missing or unreadable."""

    def __init__(self, notes: list[str]):
        self.notes, self.cache, self.missing = notes, {}, defaultdict(int)

    def get(self, rec: dict):
        f = Path(rec["_dir"]) / "traj" / f"run_{int(rec['run']):04d}.npz"
        if f not in self.cache:
            try:
                with np.load(f, allow_pickle=False) as d:
                    self.cache[f] = {
                        k: d[k]
                        for k in ("poses", "feature_error", "T_world_goal", "pbvs_poses")
                        if k in d
                    }
                if "poses" not in self.cache[f] or "T_world_goal" not in self.cache[f]:
                    raise ValueError("no poses or T_world_goal")
                _check_trajectory(self.cache[f])
            except (OSError, ValueError, KeyError) as e:
                self.cache[f] = None
                self.missing[rec["_dir"]] += 1
                if not isinstance(e, FileNotFoundError):
                    self.notes.append(f"{f}: unreadable trajectory ({e}); left out of the plots")
        return self.cache[f]

    def report_missing(self) -> None:
        """One note: records without trajectories (records-only copies, assets/measured) are
        told once, not once per directory."""
        if len(self.missing) == 1:
            ((d, n),) = self.missing.items()
            where = f"{d}: {n} run(s)"
        elif self.missing:
            first = next(iter(self.missing))
            where = (
                f"{sum(self.missing.values())} run(s) in {len(self.missing)} run directories "
                f"({first} and others)"
            )
        else:
            return
        self.notes.append(
            f"{where} without a readable traj/run_*.npz; left out of the trajectory plots"
        )
        self.missing.clear()


def iteration_errors(traj: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(feature error (N,), translation error mm (N+1,), rotation error deg (N+1,)).

    Iteration i: the pose before control step i (i = N: the final pose). Poses logged before the
    first step (the start pose ahead of a rotation compensation) are left out.
    """
    from ..geometry import pose_error

    fe = np.asarray(traj.get("feature_error", np.zeros(0)), float).reshape(-1)
    poses = np.asarray(traj["poses"], float)
    n = len(fe) if len(fe) else len(poses) - 1
    P = poses[len(poses) - n - 1 :]
    t, r = pose_error(P, np.asarray(traj["T_world_goal"], float))
    return fe, 1000.0 * np.atleast_1d(t), np.degrees(np.atleast_1d(r))


def _hold_pad(seqs: list[np.ndarray]) -> np.ndarray:
    """(R, L) with every sequence held at its last value up to the longest one."""
    L = max(len(s) for s in seqs)
    out = np.full((len(seqs), L), np.nan)
    for i, s in enumerate(seqs):
        if len(s):
            out[i, : len(s)] = s
            out[i, len(s) :] = s[-1]
    return out


def plot_error_vs_iteration(groups: list[ServoGroup], trajs: _TrajCache, path: Path):
    fig = _figure(15, 5)
    axes = fig.subplots(1, 3)
    colors = _colors(len(groups))
    titles = (
        "Feature error ‖s − s*‖",
        "Translation error to the desired pose",
        "Rotation error to the desired pose",
    )
    ylabels = (
        "feature error (normalized image coords; DVS: grey levels)",
        "translation error (mm)",
        "rotation error (deg)",
    )
    drawn = [False, False, False]
    for g, c in zip(groups, colors, strict=True):
        series = [[], [], []]
        for rec in g.records:
            tr = trajs.get(rec)
            if tr is None:
                continue
            for k, s in enumerate(iteration_errors(tr)):
                series[k].append(s)
        for k, seqs in enumerate(series):
            if not seqs or max(len(s) for s in seqs) == 0:
                continue
            A = _hold_pad(seqs)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                q1, med, q3 = np.nanpercentile(A, [25, 50, 75], axis=0)
            if not np.isfinite(med).any():
                continue
            x = np.arange(A.shape[1])
            axes[k].plot(x, med, color=c, lw=1.5, label=f"{g.label} (n={len(seqs)})")
            axes[k].fill_between(x, q1, q3, color=c, alpha=0.2, lw=0)
            drawn[k] = drawn[k] or bool((med > 0).any())
    for ax, title, ylabel, ok in zip(axes, titles, ylabels, drawn, strict=True):
        ax.set_title(title)
        ax.set_xlabel("iteration (control step)")
        ax.set_ylabel(ylabel)
        if ok:
            ax.set_yscale("log")
            ax.grid(True, which="both", alpha=0.3)
        elif not ax.lines:
            ax.text(
                0.5,
                0.5,
                "no data in these logs\n(e.g. PBVS has no feature error)",
                ha="center",
                va="center",
                transform=ax.transAxes,
            )
    handles, labels = axes[1].get_legend_handles_labels()
    if handles:
        fig.legend(
            handles, labels, loc="outside lower center", ncols=min(3, len(labels)), fontsize=8
        )
    fig.suptitle(
        "Errors vs iteration: median (line) and quartiles (band) over runs; a run that "
        "stopped is held at its last value"
    )
    return _save(fig, path)


def plot_trajectories(g: ServoGroup, trajs: _TrajCache, sample: int, path: Path):
    import mpl_toolkits.mplot3d  # noqa: F401 - registers the 3d projection

    fig = _figure(13, 6)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    scene = g.config.get("scene") or {}
    w, h = scene.get("poster_width_m"), scene.get("poster_height_m")
    z = scene.get("poster_z_m", 0.0)
    if w and h:  # world: texture up = +x, texture right = -y
        xs = np.array([h, h, -h, -h, h]) / 2
        ys = np.array([w, -w, -w, w, w]) / 2
        ax3.plot(xs, ys, np.full(5, z), color="0.4", lw=1, label="poster")
        ax2.plot(xs, ys, color="0.4", lw=1, label="poster")
    shown, goal = 0, None
    for rec in g.records:
        if shown >= sample:
            break
        tr = trajs.get(rec)
        if tr is None:
            continue
        p = np.asarray(tr["poses"])[:, :3, 3]
        goal = np.asarray(tr["T_world_goal"])[:3, 3]
        ok = bool(rec["converged"])
        color = "tab:green" if ok else "tab:red"
        lab = "converged" if ok else "not converged"
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], color=color, lw=1.2, label=lab)
        ax2.plot(p[:, 0], p[:, 1], color=color, lw=1.2, label=lab)
        ax3.scatter(*p[0], color=color, marker="o", s=15)
        ax2.scatter(p[0, 0], p[0, 1], color=color, marker="o", s=15)
        ax2.annotate(str(rec["run"]), (p[0, 0], p[0, 1]), fontsize=7)
        if "pbvs_poses" in tr:
            q = np.asarray(tr["pbvs_poses"])[:, :3, 3]
            ax3.plot(
                q[:, 0], q[:, 1], q[:, 2], color="0.5", ls="--", lw=0.8, label="PBVS reference"
            )
            ax2.plot(q[:, 0], q[:, 1], color="0.5", ls="--", lw=0.8, label="PBVS reference")
        shown += 1
    if goal is not None:
        ax3.scatter(*goal, color="k", marker="*", s=80, label="desired pose")
        ax2.scatter(goal[0], goal[1], color="k", marker="*", s=80, label="desired pose")
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.set_title("3D")
    ax3.set_aspect("equal", adjustable="datalim")
    ax2.set_xlabel("x (m)")
    ax2.set_ylabel("y (m)")
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.set_title("Top view (start poses marked with run id)")
    ax2.grid(True, alpha=0.3)
    handles, labels = ax2.get_legend_handles_labels()
    uniq = dict(zip(labels, handles, strict=True))
    ax2.legend(uniq.values(), uniq.keys(), fontsize=8, loc="best")
    if shown == 0:
        ax2.text(0.5, 0.5, "no trajectory files found", ha="center", transform=ax2.transAxes)
    fig.suptitle(f"Camera trajectories: {g.label}, first {shown} run(s) (world frame)")
    return _save(fig, path)


_FEW_RUNS = 5  # bins with fewer runs than this are drawn hollow: their rate says little


#: above this many rows, convergence vs rotation is drawn as one panel per set of starts
_ONE_AXES_ROWS = 6


def _perturbation_at(words: list[str]) -> int:
    """Index of a run label's perturbation word ("unperturbed", "perturbed (...)"): run
    labels put the method and its options before it, the conditions from it on."""
    return next((i for i, x in enumerate(words) if x in ("unperturbed", "perturbed")), len(words))


def _split_label(labels: list[str]) -> tuple[str, list[str], str]:
    """(common word prefix, the middles, common word suffix) of labels: what tells the rows
    of one panel apart, and what they share. The prefix ends, and the suffix starts, no later
    and no earlier than the perturbation, so a row's name keeps its options whole and a
    difference in the conditions (the texture filter) keeps its words around it. A middle
    that is empty keeps the prefix (the method); a single label is its own prefix with an
    empty middle."""
    words = [lab.split(" ") for lab in labels]
    if len(set(labels)) == 1:
        return labels[0], list(labels), ""
    at = [_perturbation_at(w) for w in words]
    pre = 0
    while pre < min(at) and len({w[pre] for w in words}) == 1:
        pre += 1
    most = min(len(w) - a for w, a in zip(words, at, strict=True))
    suf = 0
    while suf < most and len({w[len(w) - 1 - suf] for w in words}) == 1:
        suf += 1
    prefix = " ".join(words[0][:pre])
    suffix = " ".join(words[0][len(words[0]) - suf :]) if suf else ""
    middles = [" ".join(w[pre : len(w) - suf]) or prefix for w in words]
    return prefix, middles, suffix


def _method_part(label: str) -> str:
    """The words of a run label before its perturbation: the method and its options, the
    same for one configuration in every panel (its colour)."""
    words = label.split(" ")
    return " ".join(words[: _perturbation_at(words)])


def _rate_by_bin(g: ServoGroup, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(runs per bin, converged % per bin, NaN where a bin is empty) of a row."""
    deg = np.array([float(r["initial_error_deg"]) for r in g.records])
    conv = np.array([bool(r["converged"]) for r in g.records])
    idx = np.clip(np.digitize(deg, edges) - 1, 0, len(edges) - 2)
    n = np.bincount(idx, minlength=len(edges) - 1)
    k = np.bincount(idx, weights=conv, minlength=len(edges) - 1)
    return n, np.where(n > 0, 100 * k / np.maximum(n, 1), np.nan)


def _draw_rate_panel(ax, axn, rows, edges, colors, labels) -> None:
    mids = (edges[:-1] + edges[1:]) / 2
    for g, c, lab in zip(rows, colors, labels, strict=True):
        n, rate = _rate_by_bin(g, edges)
        ax.plot(mids, rate, marker="o", color=c, label=lab)
        few = (n > 0) & (n < _FEW_RUNS)  # a rate of one or two runs: drawn hollow
        ax.plot(mids[few], rate[few], "o", mfc="white", mec=c, zorder=3)
        axn.step(edges, np.r_[n, n[-1]], where="post", color=c, lw=1)
    ax.set_ylabel("converged (%)")
    ax.set_ylim(-3, 103)
    ax.grid(True, alpha=0.3)
    axn.set_xlabel("initial rotation error to the desired pose (deg)")
    axn.set_ylabel("runs")
    axn.grid(True, alpha=0.3)


def plot_convergence_vs_rotation(groups: list[ServoGroup], path: Path, width: float = 20.0):
    """Converged share per bin of initial rotation error, each row a line, with the runs per
    bin below. Up to _ONE_AXES_ROWS rows share one plot; more are drawn as one panel per set
    of starts (tables.starts_key: the same scene, poses, perturbation and protocol), each
    titled by what its rows share and with the same colour for the same method everywhere."""
    degs = [float(r["initial_error_deg"]) for g in groups for r in g.records]
    lo, hi = math.floor(min(degs) / width), math.floor(max(degs) / width) + 1
    edges = width * np.arange(lo, hi + 1, dtype=float)
    title = (
        f"Convergence vs initial rotation error ({width:g}° bins; hollow: fewer than "
        f"{_FEW_RUNS} runs in the bin)"
    )
    panels: dict[str, list[ServoGroup]] = {}
    for g in groups:
        panels.setdefault(starts_key(g), []).append(g)
    if len(groups) <= _ONE_AXES_ROWS or len(panels) == 1:
        fig = _figure(10, 7)
        ax, axn = fig.subplots(2, 1, sharex=True, height_ratios=[3, 1])
        _draw_rate_panel(ax, axn, groups, edges, _colors(len(groups)), [g.label for g in groups])
        # below the plot: with many rows a legend inside covers the curves
        fig.legend(loc="outside lower center", ncols=1 if len(groups) > 4 else 2, fontsize=8)
        ax.set_title(title)
        return _save(fig, path)
    split = [_split_label([g.label for g in rows]) for rows in panels.values()]
    methods = list(dict.fromkeys(_method_part(g.label) for g in groups))
    color_of = dict(zip(methods, _colors(len(methods)), strict=True))
    ncols = 2
    nrows = math.ceil(len(panels) / ncols)
    tallest = max(len(rows) for rows in panels.values())
    fig = _figure(15, nrows * (4.2 + 0.17 * tallest))
    subs = np.atleast_1d(fig.subfigures(nrows, ncols, squeeze=False).ravel())
    for sub, rows, (prefix, middles, suffix) in zip(subs, panels.values(), split, strict=False):
        ax, axn = sub.subplots(2, 1, sharex=True, height_ratios=[3, 1])
        colors = [color_of[_method_part(g.label)] for g in rows]
        _draw_rate_panel(ax, axn, rows, edges, colors, middles)
        shared = " · ".join(p for p in (prefix, suffix) if p) if len(rows) > 1 else prefix
        ax.set_title(shared or "(rows with these starts)", fontsize=9)
        if len(rows) > 1:
            sub.legend(loc="outside lower center", ncols=1, fontsize=7)
    for sub in subs[len(panels) :]:
        sub.set_visible(False)
    fig.suptitle(title + "; one panel per set of starts")
    return _save(fig, path)


def plot_alpha_sweep(families, summaries: dict, path: Path):
    fig = _figure(12, 5)
    axes = fig.subplots(1, 2)
    for (label, gs), c in zip(families, _colors(len(families)), strict=True):
        a = [float(g.servo["alpha"]) for g in gs]
        for ax, key in ((axes[0], "length_ratio"), (axes[1], "end_error_mm")):
            m = [summaries[g.label][key][0] for g in gs]
            s = [summaries[g.label][key][1] for g in gs]
            ax.errorbar(a, m, yerr=s, color=c, marker="o", capsize=3, label=label)
    axes[0].set_ylabel("trajectory length ratio (camera path / PBVS path)")
    axes[0].set_title("Length ratio vs α")
    axes[1].set_ylabel("translation end error (mm)")
    axes[1].set_title("End error vs α")
    for ax in axes:
        ax.set_xlabel("α (EMA weight of the new velocity)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("α sweep (cf. paper Fig. 5): mean ± std over converged runs")
    return _save(fig, path)


def plot_frame_rate(timings: list[dict], machine: str, path: Path):
    dense = [r for r in timings if r.get("input_size") is not None]
    sparse = sorted(
        (r for r in timings if r.get("input_size") is None), key=lambda r: r["backbone"]
    )
    betas = sorted({r.get("beta") for r in dense}, key=lambda b: (b is None, b or 0)) or [None]
    fig = _figure(max(8.0, 4.8 * len(betas) + 1), 5.5)
    axes = np.atleast_1d(fig.subplots(1, len(betas), sharey=True, squeeze=False)[0])
    backbones = sorted({r["backbone"] for r in dense})
    colors = dict(
        zip(
            backbones + [r["backbone"] for r in sparse],
            _colors(len(backbones) + len(sparse)),
            strict=True,
        )
    )
    for ax, beta in zip(axes, betas, strict=True):
        for b in backbones:
            rs = sorted(
                (r for r in dense if r["backbone"] == b and r.get("beta") == beta),
                key=lambda r: r["input_size"],
            )
            if rs:
                ax.plot(
                    [r["input_size"] for r in rs],
                    [_fps(r) for r in rs],
                    marker="o",
                    color=colors[b],
                    label=b,
                )
        for r in sparse:
            ax.axhline(
                _fps(r),
                color=colors[r["backbone"]],
                ls="--",
                lw=1,
                label=f"{r['backbone']} (full image)",
            )
        ax.set_yscale("log")
        ax.set_xlabel("network input size S (px)")
        ax.set_title("" if beta is None else f"binning β = {beta}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        if dense:
            ax.set_xticks(sorted({r["input_size"] for r in dense}))
    axes[0].set_ylabel("frames per second (control loop, Hz), log scale")
    random_w = any("random" in str(r.get("weights", "")) for r in timings)
    note = "\nDINOv2 with random weights, timing only" if random_w else ""
    fig.suptitle(
        f"Control-loop frame rate per configuration (cf. paper Fig. 4){note}\n{machine}",
        fontsize=10,
    )
    return _save(fig, path)


def plot_convergence_vs_paper(groups: list[ServoGroup], summaries: dict, labels: dict, path: Path):
    """Convergence, unperturbed vs perturbed, per method: our rows beside the paper's.

    labels: group label -> the label to show (the unique row label and n).
    """
    from matplotlib.patches import Patch

    methods: list[str] = []
    for m in [g.servo.get("method") for g in groups] + [r.method for r in PAPER_TABLE1]:
        if m is not None and m not in methods:
            methods.append(m)
    panels = []
    for m in methods:
        bars = []  # (label, value or None, perturbed, quoted)
        for r in PAPER_TABLE1:
            if r.method == m:
                c = r.cell("convergence_pct")
                bars.append((r.label, None if c is None else c[0], r.perturbed, True))
        for g in groups:
            if g.servo.get("method") == m:
                row, _ = paper_match(g.servo)
                lab = labels[g.label] + ("" if row is not None else " - no paper row")
                v = 100 * summaries[g.label]["convergence_rate"]
                bars.append((lab, v, bool(g.servo.get("perturb")), False))
        if any(not q for *_, q in bars):
            panels.append((m, bars))
    n_bars = sum(len(b) for _, b in panels) or 1
    fig = _figure(12, 1.8 + 0.34 * n_bars + 0.5 * len(panels))
    axes = fig.subplots(
        max(len(panels), 1),
        1,
        squeeze=False,
        height_ratios=[max(len(b), 1) for _, b in panels] or [1],
    )[:, 0]
    colors = {False: "tab:blue", True: "tab:orange"}
    for ax, (m, bars) in zip(axes, panels, strict=False):
        y = np.arange(len(bars))[::-1]
        for yi, (_, v, pert, quoted) in zip(y, bars, strict=True):
            if v is None:
                ax.text(1, yi, "- (not quoted)", va="center", fontsize=7)
                continue
            ax.barh(
                yi,
                v,
                color=colors[pert],
                alpha=0.45 if quoted else 1.0,
                hatch="//" if quoted else None,
                edgecolor="0.3",
            )
            ax.text(min(v, 100) + 1, yi, f"{v:.1f}%", va="center", fontsize=7)
        ax.set_yticks(y, [b[0] for b in bars], fontsize=7)
        ax.set_xlim(0, 112)
        ax.set_title(m, fontsize=9, loc="left")
        ax.grid(True, axis="x", alpha=0.3)
    axes[-1].set_xlabel("converged runs (%)")
    handles = [
        Patch(facecolor="tab:blue", edgecolor="0.3", label="unperturbed (ours)"),
        Patch(facecolor="tab:orange", edgecolor="0.3", label="perturbed (ours)"),
        Patch(
            facecolor="tab:blue",
            alpha=0.45,
            hatch="//",
            edgecolor="0.3",
            label="unperturbed (paper, quoted)",
        ),
        Patch(
            facecolor="tab:orange",
            alpha=0.45,
            hatch="//",
            edgecolor="0.3",
            label="perturbed (paper, quoted)",
        ),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=4, fontsize=8)
    fig.suptitle(
        "Convergence per method, unperturbed vs perturbed: ours beside Scherl et al. 2025 "
        f"(Table I, {' / '.join(SECTIONS)} rows quoted where verified)",
        fontsize=10,
    )
    return _save(fig, path)

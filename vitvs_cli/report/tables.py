"""Tables of `vitvs report`: Table I (and ours beside the paper's), precision, outcomes,
paired (run-by-run convergence of rows with the same starts), frame rate.

Pure functions from grouped records to {"md", "csv", ...} strings; reading is in .inputs,
the quoted numbers in .paper. Statistics: `vitvs_cli.summary.summarize` (convergence over all runs
of a row; end error, APE, length ratio and iterations as mean +- population std over the
converged runs). Table II is `vitvs_cli.summary.table2`, shared with grasp-sim's own print.
"""

from __future__ import annotations

import csv
import io
import json
import statistics
from collections import defaultdict

import numpy as np

from ..records import STOP_REASONS
from ..summary import (
    CONTROLLER_STAGES,
    LONG_PATH,
    STAT_KEYS,
    TARGET_DEG,
    TARGET_MM,
    csv_num,
    format_table,
    mean_std,
    mean_std_text,
    median_mean_std,
    precision_summary,
    summarize,
)
from .inputs import ServoGroup, _machine, row_facts
from .paper import (
    COLUMN_KEYS,
    COLUMNS,
    PAPER_NOTE,
    PAPER_RUNS,
    PAPER_SOURCE,
    PAPER_TABLE1,
    fmt_cell,
    paper_match,
    quoted_table1_md,
    quoted_table2_md,
)

_STATS = STAT_KEYS


#: what each APE / length-ratio reference (servo-sim's ape_reference, sim/metrics.py) measures
RULERS = {
    "authors": "the authors' ruler (APE against the straight line from the first recorded "
    "pose to the goal walked in as many steps as the run took; length ratio over that straight "
    "distance)",
    "pbvs": "against the ideal PBVS run from the same start",
    "line": "against the straight segment from the start to the goal",
}


def ruler_note(groups: list[ServoGroup]) -> str:
    """The sentence that says which ruler the rows' APE and length ratio were measured with."""
    used = sorted({str(g.servo.get("ape_reference")) for g in groups})
    if len(used) == 1:
        return f"APE and length ratio: {RULERS.get(used[0], used[0])}."
    parts = "; ".join(f"ape_reference {u}: {RULERS.get(u, u)}" for u in used)
    return f"APE and length ratio, per row's ape_reference: {parts}."


def table1(groups: list[ServoGroup], with_paper: bool) -> dict:
    """{"md", "csv", "tex", "summaries"}: the three renderings of Table I."""
    summaries = {g.label: summarize(g.records) for g in groups}
    md_rows = {}
    for label, s in summaries.items():
        md_rows[label] = {**s, "runs": f"{s['runs']} ({s['converged']} conv.)"}
    quoted = PAPER_TABLE1 if with_paper else ()
    md = format_table(md_rows)
    md += (
        "\n\nruns: all runs of the row (n = the converged ones). Converged: " + VERDICT_NOTE + ". "
        "End error, APE, length ratio and iterations: mean ± std (population) over the n "
        "converged runs. " + ruler_note(groups)
    )
    if quoted:
        md += "\n\nThe paper's Table I (quoted):\n\n" + quoted_table1_md() + "\n\n" + PAPER_NOTE

    header = ["source", "label", "method", "backbone", "perturb", "rotation_compensation"]
    header += ["input_size", "beta", "alpha", "gain", "num_pairs", "runs", "converged"]
    header += ["convergence_pct"] + [f"{k}_{m}" for k in _STATS for m in ("mean", "std")]
    header += ["seeds", "dirs"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for g in groups:
        s, sv = summaries[g.label], g.servo
        backbone = sv.get("backbone") if sv.get("method") == "vitvs" else ""  # as paper rows
        row = ["measured", g.label, sv.get("method"), backbone, sv.get("perturb") or ""]
        row += [sv.get(k) for k in ("rotation_compensation", "input_size", "beta", "alpha")]
        row += [sv.get("gain"), sv.get("num_pairs"), s["runs"], s["converged"]]
        row += [csv_num(100 * s["convergence_rate"])]
        row += [csv_num(v) for k in _STATS for v in s[k]]
        row += [" ".join(map(str, g.seeds)), " ".join(map(str, g.dirs))]
        w.writerow(row)
    for r in quoted:
        backbone = "dinov2_vits14" if r.method == "vitvs" else ""
        rot = "" if r.method != "vitvs" else r.rotation_compensation
        row = [PAPER_SOURCE, r.label, r.method or r.name, backbone, "paper" if r.perturbed else ""]
        runs = PAPER_RUNS if r.felton is False else ""  # the Felton et al. rows: not verified
        row += [rot] + [""] * 5 + [runs, ""]
        conv = r.cell("convergence_pct")
        row += [csv_num(conv[0]) if conv else ""]
        for k in _STATS:
            c = r.cell(k)
            row += ["", ""] if c is None else [csv_num(c[0]), csv_num(c[1])]
        w.writerow(row + ["", ""])

    tex = [
        "% Table I of vitvs report (planar-poster benchmark). mean $\\pm$ std over the n "
        "converged runs.",
        "\\begin{tabular}{lrrrcccccc}",
        "\\toprule",
        "Configuration & Runs & Conv.\\ [\\%] & $n$ & End err.\\ [mm] & End err.\\ [$^\\circ$] "
        "& APE [cm] & APE [$^\\circ$] & Length ratio & Iterations \\\\",
        "\\midrule",
    ]
    fmts = {"end_error_mm": ".2f", "end_error_deg": ".3f", "ape_cm": ".2f", "ape_deg": ".2f"}
    fmts.update(length_ratio=".3f", iterations=".0f")

    def tex_row(label, runs, conv, n, s):
        cells = [_tex_escape(label), str(runs), f"{conv:.1f}", str(n)]
        for k in _STATS:
            text = mean_std_text(s[k], fmts[k], pm=" \\pm ")
            cells.append("--" if text == "-" else f"${text}$")
        return " & ".join(cells) + " \\\\"

    for g in groups:
        s = summaries[g.label]
        tex.append(tex_row(g.label, s["runs"], 100 * s["convergence_rate"], s["converged"], s))
    if quoted:
        tex.append("\\midrule")
        for r in quoted:
            runs = str(PAPER_RUNS) if r.felton is False else "--"
            cells = [_tex_escape(r.label), runs, r.text("convergence_pct").replace("-", "--")]
            cells.append("--")
            for k in _STATS:
                c = r.cell(k)
                cells.append("--" if c is None else "$" + r.text(k) + "$")
            tex.append(" & ".join(cells).replace("±", "\\pm") + " \\\\")
    tex += ["\\bottomrule", "\\end{tabular}"]
    return {"md": md, "csv": buf.getvalue(), "tex": "\n".join(tex) + "\n", "summaries": summaries}


#: What "converged" means in every table: the protocol's verdict, stored in each run line.
VERDICT_NOTE = (
    "the protocol's verdict: translation and rotation error each below 10% of the initial "
    "ones; under --protocol authors only at the velocity-trend stop or the cap, and the "
    "initial errors are those of the start after rotation compensation (the run line's "
    "rolled_start_error_*, where written), under strict at any stop against the sampled "
    "pose (initial_error_*)"
)


def _coarse_key(g: ServoGroup) -> str | None:
    """The row key of the same configuration without refinement; None for a row without."""
    servo = g.config["servo"]
    if servo.get("refine") in (None, "none"):
        return None
    coarse = {**g.config, "servo": {**servo, "refine": "none", "refine_options": {}}}
    return json.dumps(coarse, sort_keys=True, default=str)


def _mms(v: tuple[float, float, float], digits: int) -> str:
    """'median / mean ± std' as median_mean_std returns it; the value alone for one."""
    med, mean, std = v
    if not np.isfinite(med):
        return "-"
    if not np.isfinite(std):
        return f"{med:.{digits}f}"
    return f"{med:.{digits}f} / {mean:.{digits}f} ± {std:.{digits}f}"


def precision_table(groups: list[ServoGroup]) -> dict:
    """{"md", "csv"}: medians beside means, the runs within the precision target and the
    controller's time per stage; "cost" is a refined row's controller time over that of the
    same configuration with --refine none, where that row is among the inputs, over the runs
    both rows have (the same --seed and run number; the pose seed is the same in both rows);
    "own cost" the refined runs' controller
    time over it less the refine stage (precision_summary)."""
    sums = {g.key: precision_summary(g.records) for g in groups}
    by_key = {g.key: g for g in groups}
    stage_cols = " | ".join(f"{k} ms" for k in CONTROLLER_STAGES)
    md = [
        f"| row | converged | in target | end error mm | end error ° | APE cm | length ratio | "
        f"> {LONG_PATH:g} | controller ms | {stage_cols} | cost | own cost |",
        "|---" * (11 + len(CONTROLLER_STAGES)) + "|",
    ]
    header = ["label", "runs", "converged", "in_target", "long_paths"]
    for k in ("end_error_mm", "end_error_deg", "ape_cm", "length_ratio", "iterations"):
        header += [f"{k}_median", f"{k}_mean", f"{k}_std"]
    header += ["controller_ms"] + [f"{k}_ms" for k in CONTROLLER_STAGES]
    header += ["cost", "cost_runs", "own_cost"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for g in groups:
        p = sums[g.key]
        base = by_key.get(_coarse_key(g) or "")
        cost, shared = _shared_cost(g, base) if base is not None else (float("nan"), 0)
        own = p["own_cost"] if _coarse_key(g) is not None else float("nan")
        ctl = p["controller_ms"]
        stages = " | ".join(
            "-" if not np.isfinite(p["stages_ms"][k]) else f"{p['stages_ms'][k]:.1f}"
            for k in CONTROLLER_STAGES
        )
        md.append(
            f"| {g.label} | {p['converged']}/{p['runs']} | {p['in_target']} | "
            f"{_mms(p['end_error_mm'], 2)} | {_mms(p['end_error_deg'], 3)} | "
            f"{_mms(p['ape_cm'], 1)} | {_mms(p['length_ratio'], 2)} | {p['long_paths']} | "
            f"{'-' if not np.isfinite(ctl) else f'{ctl:.1f}'} | {stages} | "
            f"{'-' if not np.isfinite(cost) else f'{cost:.2f}x ({shared} runs)'} | "
            f"{'-' if not np.isfinite(own) else f'{own:.2f}x'} |"
        )
        row = [g.label, p["runs"], p["converged"], p["in_target"], p["long_paths"]]
        for k in ("end_error_mm", "end_error_deg", "ape_cm", "length_ratio", "iterations"):
            row += [csv_num(v) for v in p[k]]
        row += [csv_num(ctl)] + [csv_num(p["stages_ms"][k]) for k in CONTROLLER_STAGES]
        w.writerow(row + [csv_num(cost), shared, csv_num(own)])
    note = (
        f"\n\nin target: converged runs that end within {TARGET_MM:g} mm and {TARGET_DEG:g}°. "
        "End error, APE and length ratio: median / mean ± std (population) over the converged "
        f"runs; > {LONG_PATH:g}: converged runs with a longer length ratio. Controller and "
        "stages: median over all runs of each run's mean time per iteration (a stage a run "
        "does not have counts 0). cost: the controller time over that of the same "
        "configuration with --refine none, where that row is among the inputs, medians over "
        "the runs both rows have, by --seed and run number (timings from the machines and "
        "sittings the runs ran in, "
        "so a busy machine moves it either way); own cost: each refined run's controller "
        "time over it less the refine stage, median over the runs (measured within each run)."
    )
    return {"md": "\n".join(md) + note, "csv": buf.getvalue()}


def _shared_cost(g: ServoGroup, base: ServoGroup) -> tuple[float, int]:
    """Median controller time of g's runs over that of base's, on the runs both have."""

    def ctl(rs: list[dict]) -> dict:
        out = {}
        for r in rs:
            v = (r.get("time_per_iteration_ms") or {}).get("control_total")
            if v is not None:
                out[json.dumps(r.get("_seed")), r["run"]] = v
        return out

    return _paired_cost(ctl(g.records), ctl(base.records))


def _paired_cost(a: dict, b: dict) -> tuple[float, int]:
    """(median of a's times over the median of b's, how many) on the keys both have: the
    same runs (servo-sim) or trials (grasp-sim), so rows of other lengths compare alike."""
    shared = sorted(a.keys() & b.keys())
    if not shared:
        return float("nan"), 0
    den = float(np.median([b[k] for k in shared]))
    return (float(np.median([a[k] for k in shared])) / den if den > 0 else float("nan")), len(
        shared
    )


#: Lower edges of the wrapped-share bins of `outcomes_table` (the share of a perturbed
#: texture's texels that the 8-bit cast wrapped, or clipped: perturb_wrapped_fraction).
WRAP_BINS = (0.0, 0.05, 0.10, 0.15, 0.20)


def _wrap_bin_names() -> list[str]:
    edges = [f"{100 * e:g}%" for e in WRAP_BINS]
    names = [f"< {edges[1]}"] + [f"{a}-{b}" for a, b in zip(edges[1:-1], edges[2:], strict=True)]
    return names + [f">= {edges[-1]}"]


def outcomes_table(groups: list[ServoGroup]) -> dict:
    """{"md", "csv"}: how each row's runs ended (by stop reason, with the converged ones of
    each) and, where the runs carry the perturbation's wrapped share, convergence by that
    share: what decides the perturbed rows (README, "Under --protocol authors")."""
    names = _wrap_bin_names()
    md = [
        "| row | runs | converged | "
        + " | ".join(STOP_REASONS)
        + " | wrapped (mean) | "
        + " | ".join(names)
        + " |",
        "|---" * (4 + len(STOP_REASONS) + len(names)) + "|",
    ]
    header = ["label", "runs", "converged"]
    header += [f"{r}_{k}" for r in STOP_REASONS for k in ("runs", "converged")]
    header += ["wrapped_mean", "wrapped_runs"]
    header += [f"wrapped_bin{i}_{k}" for i in range(len(names)) for k in ("runs", "converged")]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    unknown = 0
    for g in groups:
        rs = g.records
        conv = sum(bool(r["converged"]) for r in rs)
        other = sorted({r["stop_reason"] for r in rs} - set(STOP_REASONS))
        unknown += sum(r["stop_reason"] in other for r in rs)
        cells, row = [], [g.label, len(rs), conv]
        for reason in STOP_REASONS:
            sub = [r for r in rs if r["stop_reason"] == reason]
            c = sum(bool(r["converged"]) for r in sub)
            cells.append(f"{len(sub)} ({c} conv.)" if sub else "0")
            row += [len(sub), c]
        wrapped = [r for r in rs if r.get("perturb_wrapped_fraction") is not None]
        if wrapped:
            shares = [float(r["perturb_wrapped_fraction"]) for r in wrapped]
            mean = float(np.mean(shares))
            part = "" if len(wrapped) == len(rs) else f" of {len(wrapped)}"
            cells.append(f"{100 * mean:.1f}%{part}")
            row += [csv_num(mean), len(wrapped)]
            edges = [*WRAP_BINS[1:], float("inf")]
            lo = WRAP_BINS[0]
            for hi in edges:
                sub = [r for r, f in zip(wrapped, shares, strict=True) if lo <= f < hi]
                c = sum(bool(r["converged"]) for r in sub)
                cells.append(f"{c}/{len(sub)}")
                row += [len(sub), c]
                lo = hi
        else:
            cells += ["-"] * (1 + len(names))
            row += ["", 0] + [""] * (2 * len(names))
        md.append(f"| {g.label} | {len(rs)} | {conv}/{len(rs)} | " + " | ".join(cells) + " |")
        w.writerow(row)
    note = (
        "\n\nStop reasons: diverged (the protocol's divergence abort), settled (the velocity-"
        "trend stop of `--protocol authors`, the settle rule of `strict`), max_iterations (the "
        "cap), lost (too few pairs for too long); (n conv.): those of them that converged "
        "(" + VERDICT_NOTE + "). Wrapped: the share of the perturbed texture's "
        "texels that the 8-bit cast wrapped (`--perturb authors`) or clipped (`clipped`), per "
        "run; the bins give converged/runs; '-': unperturbed, or records without the share."
    )
    if unknown:
        note += f" {unknown} run(s) with another stop reason are in no column."
    return {"md": "\n".join(md) + note, "csv": buf.getvalue()}


def starts_key(g: ServoGroup) -> str:
    """What makes two rows' run i the same start, judged by the same ruler: the scene (the
    poster by its pixels, not its path), the pose seed, the perturbation mode and the protocol
    (whose stop rules give the verdict). The texture filter, the method and its options may
    differ: those are what a paired comparison compares. The poster is its content hash, or
    its path in records written before hashes were (so two such posters never pair), or
    none (the built-in poster, whether the record writes a null hash or none at all)."""
    scene = dict(g.config.get("scene") or {})
    sha, path = scene.pop("poster_image_sha256", None), scene.pop("poster_image", None)
    scene["poster"] = sha if sha is not None else (f"path {path}" if path else None)
    servo = g.servo
    key = [scene, servo.get("pose_seed"), servo.get("perturb"), servo.get("protocol")]
    return json.dumps(key, sort_keys=True)


def _same_textures(a: dict, b: dict) -> bool:
    return all(a.get(k) == b.get(k) for k in ("perturb_texture", "perturb_seed"))


def _paired_runs(a: list[dict], b: list[dict]) -> list[tuple[dict, dict]]:
    """Run i of one row with run i of the other (the same start), where both drew the same
    texture. Rows with a seed in common pair run i of the same seed only (a row that pools
    seeds holds run i once per seed); rows with none pair run i across their seeds where
    each holds it once (where a row holds it for several seeds, which to pair is not known)."""

    def seed(r: dict) -> str:
        return json.dumps(r.get("_seed"))

    if {seed(r) for r in a} & {seed(r) for r in b}:
        same = {(seed(r), r["run"]): r for r in b}
        cand = [(r, same[k]) for r in a if (k := (seed(r), r["run"])) in same]
    else:
        runs_a: dict[int, list[dict]] = defaultdict(list)
        runs_b: dict[int, list[dict]] = defaultdict(list)
        for r in a:
            runs_a[r["run"]].append(r)
        for r in b:
            runs_b[r["run"]].append(r)
        cand = [
            (runs_a[k][0], runs_b[k][0])
            for k in sorted(runs_a.keys() & runs_b.keys())
            if len(runs_a[k]) == len(runs_b[k]) == 1
        ]
    return [(x, y) for x, y in cand if _same_textures(x, y)]


def paired_table(groups: list[ServoGroup]) -> dict | None:
    """{"md", "csv"}: run-by-run convergence of every two rows with the same starts (the same
    scene, pose seed and perturbation; runs paired by id, and only where both drew the same
    texture): converged in both, in one only, in neither, with McNemar's exact test on the
    runs where they disagree. None when no two rows share their starts."""
    from scipy.stats import binomtest

    by_starts: dict[str, list[ServoGroup]] = {}
    for g in groups:
        by_starts.setdefault(starts_key(g), []).append(g)
    md = [
        "| row A | row B | paired runs | both | A only | B only | neither | p (McNemar) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["row_a", "row_b", "paired", "both", "a_only", "b_only", "neither", "p_mcnemar"])
    any_pair = False
    for rows in by_starts.values():
        for i in range(len(rows)):
            for j in range(i + 1, len(rows)):
                pairs = _paired_runs(rows[i].records, rows[j].records)
                if not pairs:
                    continue
                any_pair = True
                n_a = sum(a["converged"] and not b["converged"] for a, b in pairs)
                n_b = sum(b["converged"] and not a["converged"] for a, b in pairs)
                both = sum(a["converged"] and b["converged"] for a, b in pairs)
                neither = len(pairs) - both - n_a - n_b
                p = binomtest(n_a, n_a + n_b, 0.5).pvalue if n_a + n_b else 1.0
                la, lb = rows[i].label, rows[j].label
                md.append(
                    f"| {la} | {lb} | {len(pairs)} | {both} | {n_a} | {n_b} | {neither} | {p:.2g} |"
                )
                w.writerow([la, lb, len(pairs), both, n_a, n_b, neither, csv_num(p)])
    if not any_pair:
        return None
    note = (
        "\n\nRows with the same starts: the same scene (the poster by its pixels), pose seed, "
        "perturbation and protocol (rows of two protocols are never paired: their verdicts "
        "come from other stop rules), whatever the method, its options or the texture "
        "filter; run i of one is paired with run i of the other where both drew the same "
        "texture (rows with a seed in common: run i of the same seed). p: McNemar's "
        "exact test (two-sided binomial on the runs only one row converges): how likely a "
        "split at least this uneven is if the two rows converged equally often."
    )
    return {"md": "\n".join(md) + note, "csv": buf.getvalue()}


def _coarse_trials_key(key: str | None) -> str | None:
    """A grasp configuration key (report.read_trials' `_config`) with --refine none; None for
    a configuration without refinement or a file without config.json."""
    if key is None:
        return None
    cfg = json.loads(key)
    gs = cfg.get("grasp_sim") or {}
    if gs.get("refine") in (None, "none"):
        return None
    cfg["grasp_sim"] = {**gs, "refine": "none", "refine_options": {}}
    return json.dumps(cfg, sort_keys=True, default=str)


def _trial_controller_ms(t: dict) -> float | None:
    """A trial's controller time per iteration: the sum of its CONTROLLER_STAGES (ms)."""
    times = t.get("time_per_iteration_ms") or {}
    if not any(times.get(k) is not None for k in CONTROLLER_STAGES):
        return None
    return float(sum(times.get(k) or 0.0 for k in CONTROLLER_STAGES))


def grasp_precision_table(trials: list[dict]) -> dict:
    """{"md", "csv"}: per Table II column (report.read_trials' `_column`), the successes, how
    the servo stopped, the final grasp-pose error (fingertips and tilt over the executed
    grasps), the camera's end error and the controller's time per stage; "cost" is a refined
    column's controller time over that of the same configuration with --refine none, where
    that column is among the inputs (medians over the trials both columns have). Older lines
    without a field give "-"."""
    cols: dict[str, list[dict]] = {}
    keys: dict[str, str | None] = {}
    for t in trials:
        c = str(t.get("_column") or t["backbone"])
        cols.setdefault(c, []).append(t)
        keys.setdefault(c, t.get("_config"))
    ctl = {c: _median([_trial_controller_ms(t) for t in ts]) for c, ts in cols.items()}
    timed = {  # per column: a trial's controller time by the trial's identity
        c: {
            (t.get("_seed"), t.get("task"), str(t["category"]), str(t["instance"]), t["trial"]): v
            for t in ts
            if (v := _trial_controller_ms(t)) is not None and np.isfinite(v)
        }
        for c, ts in cols.items()
    }
    by_key = {k: c for c, k in keys.items() if k is not None}
    stage_cols = " | ".join(f"{k} ms" for k in CONTROLLER_STAGES)
    md = [
        "| column | successes | settled | at the cap | fingertips mm | tilt ° | camera end mm | "
        f"iterations | controller ms | {stage_cols} | cost | own cost |",
        "|---" * (11 + len(CONTROLLER_STAGES)) + "|",
    ]
    header = ["column", "trials", "successes", "settled", "at_cap", "grasps"]
    for k in ("tcp_error_mm", "tilt_deg", "end_error_mm", "iterations"):
        header += [f"{k}_median", f"{k}_mean", f"{k}_std"]
    header += ["controller_ms"] + [f"{k}_ms" for k in CONTROLLER_STAGES] + ["cost", "own_cost"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for c, ts in cols.items():
        grasps = [t.get("grasp") or {} for t in ts]
        executed = [g for g in grasps if g.get("tcp_error_mm") is not None]
        tcp = median_mean_std(g["tcp_error_mm"] for g in executed)
        tilt = median_mean_std(g.get("tilt_deg") for g in executed)
        cam = median_mean_std(t.get("end_error_mm") for t in ts)
        its = median_mean_std(t.get("iterations") for t in ts)
        stops = [t.get("servo_stop_reason") for t in ts]
        settled, at_cap = stops.count("settled"), stops.count("max_iterations")
        ok = sum(bool(t["success"]) for t in ts)
        times = [t.get("time_per_iteration_ms") or {} for t in ts]
        stages = {k: _median([tm.get(k, 0.0) if tm else None for tm in times])
                  for k in CONTROLLER_STAGES}  # fmt: skip
        base = by_key.get(_coarse_trials_key(keys[c]) or "")
        cost = _paired_cost(timed[c], timed[base])[0] if base is not None else float("nan")
        own = _median([_own_cost(t) for t in ts])

        def ms(v: float) -> str:
            return "-" if not np.isfinite(v) else f"{v:.1f}"

        md.append(
            f"| {c} | {ok}/{len(ts)} | {settled} | {at_cap} | {_mms(tcp, 1)} | "
            f"{_mms(tilt, 1)} | {_mms(cam, 1)} | {_mms(its, 0)} | {ms(ctl[c])} | "
            + " | ".join(ms(stages[k]) for k in CONTROLLER_STAGES)
            + f" | {'-' if not np.isfinite(cost) else f'{cost:.2f}x'}"
            + f" | {'-' if not np.isfinite(own) else f'{own:.2f}x'} |"
        )
        row = [c, len(ts), ok, settled, at_cap, len(executed)]
        for v in (tcp, tilt, cam, its):
            row += [csv_num(x) for x in v]
        row += [csv_num(ctl[c])] + [csv_num(stages[k]) for k in CONTROLLER_STAGES]
        w.writerow(row + [csv_num(cost), csv_num(own)])
    note = (
        "\n\nsettled / at the cap: how the servo stopped (the rest lost the object or "
        "diverged). Fingertips and tilt: the executed grasps' error against the stored grasp "
        "on the object's true pose; camera end: the camera's distance from its goal pose at "
        "the servo's stop, all trials; median / mean ± std (population). Controller and "
        "stages: median over the trials of each trial's mean time per iteration (a stage a "
        "trial does not have counts 0). cost: the controller time over that of the same "
        "configuration with --refine none, where that column is among the inputs, over the "
        "trials both have (timings from the machines the trials ran on); own cost: the same "
        "trials' controller time over it less the refine stage (median over the trials), "
        "which a busy machine shifts less."
    )
    return {"md": "\n".join(md) + note, "csv": buf.getvalue()}


def _own_cost(t: dict) -> float | None:
    """A trial's controller time over the same step without its refine stage."""
    total = _trial_controller_ms(t)
    refine = (t.get("time_per_iteration_ms") or {}).get("refine") or 0.0
    return None if total is None or total - refine <= 0 else total / (total - refine)


def _median(xs) -> float:
    a = [x for x in xs if x is not None and np.isfinite(x)]
    return float(np.median(a)) if a else float("nan")


def _tex_escape(s: str) -> str:
    for a, b in (("\\", "\\textbackslash{}"), ("&", "\\&"), ("%", "\\%"), ("_", "\\_")):
        s = s.replace(a, b)
    return s.replace("#", "\\#").replace("$", "\\$")


def _fps(rec: dict) -> float:
    ms = float(rec["control_loop_ms"]["median"])
    return 1000.0 / ms if ms > 0 else float("nan")


def _timing_sort(rec: dict):
    dense = rec.get("input_size") is not None
    return (
        _machine(rec),
        not dense,
        str(rec["backbone"]),
        rec.get("input_size") or 0,
        rec.get("beta") or 0,
    )


def frame_rate_tables(timings: list[dict], groups: list[ServoGroup]) -> dict:
    """{"md", "csv"}: frames per second per timed configuration (+ the servo-sim logs' own)."""
    md, rows = [], []
    if timings:
        md += [
            "| machine | backbone | S (px) | β | weights | control loop (ms, median) "
            "| frames per second | repeats |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in sorted(timings, key=_timing_sort):
            ms = float(r["control_loop_ms"]["median"])
            refine = r.get("refine")  # frame_rate.py's --refine; absent in older lines
            name = f"{r['backbone']}, refine {refine}" if refine not in (None, "none") else None
            cells = [_machine(r), name or r["backbone"]]
            cells += [_dash(r.get("input_size")), _dash(r.get("beta"))]
            cells += [
                r.get("weights") or "-",
                f"{ms:.1f}",
                f"{_fps(r):.2f}",
                _dash(r.get("repeats")),
            ]
            md.append("| " + " | ".join(map(str, cells)) + " |")
            rows.append(
                [
                    "frame_rate.py",
                    _machine(r),
                    r["method"],
                    r["backbone"],
                    r.get("input_size"),
                    r.get("beta"),
                    r.get("weights") or "",
                    r.get("device") or "",
                    csv_num(ms),
                    csv_num(_fps(r)),
                    r.get("repeats"),
                ]
            )
        md.append("")
        md.append(
            "Control loop: one ViTVS.step (features of the current frame, matching, IBVS "
            "law, and the refine stage where the backbone names one) on a rendered poster "
            "view; rendering excluded. DINOv2 with random weights: timing only."
        )
    servo = []
    for g in groups:
        ms = [
            r["time_per_iteration_ms"].get("control_total")
            for r in g.records
            if isinstance(r.get("time_per_iteration_ms"), dict)
        ]
        ms = [float(x) for x in ms if x is not None and np.isfinite(x) and x > 0]
        if ms and g.servo.get("method") != "pbvs":
            servo.append((g, statistics.median(ms), len(ms)))
    if servo:
        md += [
            "",
            "Control step time recorded in the servo-sim logs (median over runs of the "
            "per-iteration mean; machines and parallel workers may differ between rows):",
            "",
        ]
        md += [
            "| configuration | runs | control step (ms) | frames per second |",
            "|---|---|---|---|",
        ]
        for g, ms, n in servo:
            md.append(f"| {g.label} | {n} | {ms:.1f} | {1000 / ms:.2f} |")
            rows.append(
                [
                    "servo-sim",
                    "",
                    g.servo.get("method"),
                    g.servo.get("backbone"),
                    g.servo.get("input_size"),
                    g.servo.get("beta"),
                    "",
                    "",
                    csv_num(ms),
                    csv_num(1000 / ms),
                    n,
                ]
            )
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        [
            "source",
            "machine",
            "method",
            "backbone",
            "input_size",
            "beta",
            "weights",
            "device",
            "control_loop_ms_median",
            "fps",
            "repeats_or_runs",
        ]
    )
    w.writerows(rows)
    return {"md": "\n".join(md), "csv": buf.getvalue(), "rows": len(rows)}


def _dash(v) -> str:
    return "-" if v is None else str(v)


# Ours beside the paper's ---------------------------------------------------------------------
def measured_cells(s: dict) -> dict[str, tuple[float, float] | None]:
    """A summary in the paper's columns: convergence (%, no std) and (mean, std) per column;
    no std (None) over a single value."""
    out: dict = {"convergence_pct": (100.0 * s["convergence_rate"], None)}
    for k in COLUMN_KEYS[1:]:
        m, sd = s[k]
        out[k] = (m, sd if np.isfinite(sd) else None) if np.isfinite(m) else None
    return out


def table1_vs_paper(groups: list[ServoGroup], summaries: dict) -> dict:
    """{"md", "csv", "lines"}: one line per measured row, the paper's matching row beside it.

    Each line holds exactly one measured row (rows of different protocols, posters or any other
    configuration value never share a line) and the difference ours - paper per column where
    both are known. "lines": [(group, paper row or None, note)].
    """
    lines = []
    for g in groups:
        row, why = paper_match(g.servo)
        lines.append((g, row, why))
    facts = ("protocol", "poster", "texture_filter", "backbone", "n")
    head = ["measured row", "protocol", "poster", "texture filter", "backbone", "runs", "paper row"]
    head += [
        f"{h} ({u}) ours / paper / diff" if u else f"{h} ours / paper / diff" for _, h, u in COLUMNS
    ]
    md = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    header = ["label", "method", "perturb", "protocol", "poster", "texture_filter", "backbone"]
    header += ["n", "paper_row", "paper_section", "note", "end_error_is"]
    for k in COLUMN_KEYS:
        header += [f"{k}_ours_mean", f"{k}_ours_std", f"{k}_paper_mean", f"{k}_paper_std"]
        header += [f"{k}_diff"]
    w.writerow(header)
    for g, row, why in lines:
        ours = measured_cells(summaries[g.label])
        lowest = _lowest_cells(g)  # the authors' evaluation's end error, where recorded
        ours.update(lowest)
        f = row_facts(g)
        cells_md, cells_csv = [], []
        for k, _, _ in COLUMNS:
            o = ours[k]
            p = row.cell(k) if row is not None else None
            fmt = ".2f" if k != "convergence_pct" else ".1f"
            diff = o[0] - p[0] if o is not None and p is not None else None
            d = "-" if diff is None else f"{diff:+{fmt}}"
            pt = row.text(k) if row is not None else "-"
            cells_md.append(f"{fmt_cell(o, fmt)} / {pt} / {d}")
            cells_csv += [
                csv_num(o[0]) if o else "",
                csv_num(o[1]) if o and o[1] is not None else "",
            ]
            cells_csv += [
                csv_num(p[0]) if p else "",
                csv_num(p[1]) if p and p[1] is not None else "",
            ]
            cells_csv += [csv_num(diff)]
        paper = row.label if row is not None else why
        if not lowest:  # the final error: say so beside the row
            paper += " (our end error: the final one)"
        cells_facts = [f[k] for k in facts]
        md.append(f"| {g.label} | " + " | ".join(cells_facts + [paper] + cells_md) + " |")
        sv = g.servo
        w.writerow(
            [g.label, sv.get("method"), sv.get("perturb") or ""]
            + cells_facts
            + [row.label if row else "", row.section if row else "", why]
            + ["lowest" if lowest else "final"]
            + cells_csv
        )
    note = (
        "One line per measured row, with the protocol, poster, texture filter, backbone and "
        "number of runs it was measured with (runs: all of them, converged or not); the paper "
        "row is the one with the same method, perturbation (any of our perturbation modes "
        "against the paper's perturbed row) and rotation compensation, for ViT-VS with the "
        "paper's backbone (DINOv2 ViT-S/14). diff = "
        "ours - paper (means), '-' where either side is unknown. Ours: convergence over all runs, "
        "the rest mean ± std over the converged runs. End error: the lowest translation and "
        "rotation error (each on its own) after any step of a converged run, which is what the "
        "authors' scripts log and their eval_conv_pose.py reports for the converged samples, "
        "where the run records have it (lowest_error_*, written since 2026-12-21); otherwise "
        "the final error, said beside the paper row. Fields the logs do not record show as "
        "'-'. " + PAPER_NOTE
    )
    return {"md": "\n".join(md) + "\n\n" + note, "csv": buf.getvalue(), "lines": lines}


def _lowest_cells(g: ServoGroup) -> dict[str, tuple[float, float | None]]:
    """{end_error_mm, end_error_deg: (mean, std)} of the lowest errors of the converged runs
    when every one of them has them (else {}: the final errors stand)."""
    conv = [r for r in g.records if r.get("converged")]
    keys = {"end_error_mm": "lowest_error_mm", "end_error_deg": "lowest_error_deg"}
    if not conv or any(r.get(v) is None for r in conv for v in keys.values()):
        return {}
    out = {}
    for k, v in keys.items():
        m, sd = mean_std(r[v] for r in conv)
        out[k] = (m, sd if np.isfinite(sd) else None)
    return out


def table2_paper_md() -> str:
    """The paper's Table II rows, quoted."""
    return quoted_table2_md()

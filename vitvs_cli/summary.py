"""Summaries of benchmark records, shared by the simulators and `report`.

Neither side owns it: `sim/` writes run and trial records, `report/` reads them, and both
summarise a list of records the same way. Pure functions on plain dicts (record lines as
vitvs_cli.records describes them); nothing here imports `sim` or `report`.

summarize / format_table (Table I): convergence rate over all runs; end error, APE, length ratio
and iterations as mean +- population std over the converged runs (NaN where no value is finite).
precision_summary: medians beside means, runs within the precision target, the controller's
time per stage (the refinement comparison of `report`).
wrong_turns: how often rotation compensation chose a turn other than the nearest quarter turn
to the true roll (servo-sim records know it).
table2 (Table II): grasp-sim trial successes per instance and category, failure reasons, box
lifting; printed by grasp-sim at the end of a run and written by `report`.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable
from typing import NamedTuple

import numpy as np

from .records import GraspTrialRecord

#: record keys summarised as mean +- std over the converged runs, in table order.
STAT_KEYS = ("end_error_mm", "end_error_deg", "ape_cm", "ape_deg", "length_ratio", "iterations")


def mean_std(xs: Iterable) -> tuple[float, float]:
    """(mean, population std) of the finite values of `xs`; (nan, nan) when there are none,
    and a NaN std for a single value (no spread measured: tables print the value alone)."""
    a = np.asarray([x for x in xs if x is not None and np.isfinite(x)], float)
    if len(a) == 0:
        return float("nan"), float("nan")
    return float(a.mean()), float(a.std()) if len(a) > 1 else float("nan")


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% (z = 1.96) Wilson score interval of a rate k/n, as fractions; (nan, nan) for n = 0.
    Unlike p +- z sqrt(p(1-p)/n) it stays inside [0, 1] and is not empty at 0/n or n/n."""
    if n <= 0:
        return float("nan"), float("nan")
    p = k / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    # exact at the ends (in floating point centre + half at k = n falls a hair below 1)
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


def summarize(records: list[dict]) -> dict:
    """Per-group summary: convergence over all runs, the rest over converged runs.

    Returns {"runs", "converged", "convergence_rate", one (mean, std) per STAT_KEYS,
    "stop_reasons": {reason: count}}.
    """
    n = len(records)
    conv = [r for r in records if r.get("converged")]
    out = {
        "runs": n,
        "converged": len(conv),
        "convergence_rate": len(conv) / n if n else float("nan"),
    }
    for key in STAT_KEYS:
        out[key] = mean_std(r.get(key) for r in conv)
    reasons: dict[str, int] = {}
    for r in records:
        reasons[r["stop_reason"]] = reasons.get(r["stop_reason"], 0) + 1
    out["stop_reasons"] = reasons
    return out


#: a chosen roll further than this from the true one is not the nearest quarter turn
WRONG_TURN_DEG = 45.0


class WrongTurns(NamedTuple):
    wrong: int  # chosen turn further than WRONG_TURN_DEG from the true roll
    judged: int  # records that know the true roll (and whose compensation decided)
    converged: int  # of the wrong ones
    unjudged: int  # rotation-compensated records without the true roll (written before it was kept)
    undecided: int = 0  # compensation made no decision (no roll): chose no turn to judge


def wrong_turns(records: list[dict]) -> WrongTurns | None:
    """How often rotation compensation chose a turn other than the nearest quarter turn, over
    the servo-sim records that know the true roll (`rotation.error_deg`) and whose compensation
    decided; None when no record is judged. Records of a resumed directory written before the
    key existed, and undecided ones (`rotation.decided` false: no roll applied), are counted
    apart."""
    rotated = [r for r in records if r.get("rotation")]
    undecided = [r for r in rotated if r["rotation"].get("decided") is False]
    decided = [r for r in rotated if r["rotation"].get("decided") is not False]
    judged = [r for r in decided if r["rotation"].get("error_deg") is not None]
    if not judged and not undecided:
        return None
    wrong = [r for r in judged if r["rotation"]["error_deg"] > WRONG_TURN_DEG]
    conv = sum(bool(r.get("converged")) for r in wrong)
    return WrongTurns(len(wrong), len(judged), conv, len(decided) - len(judged), len(undecided))


#: The precision target of a servo run (issue 11: the classical methods' precision): end error
#: at most TARGET_MM and TARGET_DEG; a converged run's path is long above LONG_PATH x the
#: reference length.
TARGET_MM = 2.0
TARGET_DEG = 0.2
LONG_PATH = 1.3
#: the controller's stages per iteration (time_per_iteration_ms keys), in table order
CONTROLLER_STAGES = ("features", "matching", "refine", "control")


def median_mean_std(xs: Iterable) -> tuple[float, float, float]:
    """(median, mean, population std) of the finite values of `xs`; NaNs when there are none,
    and a NaN std for a single value (as mean_std)."""
    a = np.asarray([x for x in xs if x is not None and np.isfinite(x)], float)
    if len(a) == 0:
        return float("nan"), float("nan"), float("nan")
    return float(np.median(a)), float(a.mean()), float(a.std()) if len(a) > 1 else float("nan")


def precision_summary(records: list[dict]) -> dict:
    """The precision view of a group of servo-sim records.

    Returns {"runs", "converged", "in_target" (converged runs within TARGET_MM and
    TARGET_DEG), "long_paths" (converged runs with length ratio > LONG_PATH), (median, mean,
    std) over the converged runs for end_error_mm, end_error_deg, ape_cm, length_ratio and
    iterations, "controller_ms" (median over all runs of the per-run mean controller time per
    iteration, "control_total"), "stages_ms": {stage: median} for CONTROLLER_STAGES over the
    same runs (0 for a stage a run does not have: no refine stage = 0 ms), and "own_cost"
    (median over those runs of the controller time over it less the refine stage: what
    refinement costs, measured within each run, so a busy machine shifts it less than a
    comparison with another row; 1.0 for a row without refinement)}.
    """
    conv = [r for r in records if r.get("converged")]
    out: dict = {"runs": len(records), "converged": len(conv)}
    out["in_target"] = sum(
        r.get("end_error_mm") is not None
        and r["end_error_mm"] <= TARGET_MM
        and r.get("end_error_deg") is not None
        and r["end_error_deg"] <= TARGET_DEG
        for r in conv
    )
    out["long_paths"] = sum((r.get("length_ratio") or 0.0) > LONG_PATH for r in conv)
    for key in ("end_error_mm", "end_error_deg", "ape_cm", "length_ratio", "iterations"):
        out[key] = median_mean_std(r.get(key) for r in conv)
    times = [r.get("time_per_iteration_ms") or {} for r in records]
    timed = [t for t in times if t.get("control_total") is not None]
    ctl = [t["control_total"] for t in timed]
    out["controller_ms"] = float(np.median(ctl)) if ctl else float("nan")
    out["stages_ms"] = {
        k: float(np.median([t.get(k) or 0.0 for t in timed])) if timed else float("nan")
        for k in CONTROLLER_STAGES
    }
    own = [
        t["control_total"] / (t["control_total"] - (t.get("refine") or 0.0))
        for t in timed
        if t["control_total"] - (t.get("refine") or 0.0) > 0
    ]
    out["own_cost"] = float(np.median(own)) if own else float("nan")
    return out


def mean_std_text(v: tuple[float, float], fmt: str, pm: str = " ± ") -> str:
    """'mean ± std' as mean_std returns it; the value alone without a std (a single value:
    its std of 0 would read as a measured spread), "-" when there is none."""
    m, sd = v
    if not np.isfinite(m):
        return "-"
    return f"{m:{fmt}}{pm}{sd:{fmt}}" if np.isfinite(sd) else f"{m:{fmt}}"


#: format_table's statistic columns and their number formats
_TABLE_FORMATS = (
    ("end_error_mm", ".2f"),
    ("end_error_deg", ".3f"),
    ("ape_cm", ".2f"),
    ("ape_deg", ".2f"),
    ("length_ratio", ".3f"),
    ("iterations", ".0f"),
)


def format_table(groups: dict[str, dict]) -> str:
    """Markdown table, one row per group label (values shaped as `summarize` returns them)."""
    head = (
        "| method | runs | converged (%) | end error (mm) | end error (°) | APE (cm) | APE (°) "
        "| length ratio | iterations |\n|---|---|---|---|---|---|---|---|---|"
    )
    rows = [head]
    for label, s in groups.items():
        rate = s["convergence_rate"]  # NaN for no runs (an empty shard): no rate, not nan%
        rows.append(
            f"| {label} | {s['runs']} | {'-' if not np.isfinite(rate) else f'{100 * rate:.1f}%'} | "
            + " | ".join(mean_std_text(s[k], f) for k, f in _TABLE_FORMATS)
            + " |"
        )
    return "\n".join(rows)


def csv_num(v) -> str:
    """A number for a CSV cell: 6 significant digits; "" for None and non-finite floats."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return f"{v:.6g}"


# Table II -----------------------------------------------------------------------------------
#: how the tables name each task (records say "box", the paper's table "box lifting")
TASK_LABELS = {"grasp": "grasp", "box": "box_lifting"}


def task_label(task: str) -> str:
    """The display name of a task as records name it (GraspTrialRecord.task_of)."""
    return TASK_LABELS.get(task, task)


def table2(trials: list[dict]) -> dict:
    """{"md", "csv"}: grasp successes per instance and category, failure reasons, box lifting.

    trials: grasp-sim trial lines (GraspTrialRecord.READABLE fields at least; the task read
    with GraspTrialRecord.task_of, so older lines count too). Cells: successes/trials (%).
    Where the lines say `same_instance`, the reference instance is tagged and each category
    and the whole get "unseen" (and "same instance") rows. A column per backbone, or per
    `_column` where the lines have one (report.read_trials: one per configuration).
    """
    task_of = GraspTrialRecord.task_of
    backbones = sorted({_column(t) for t in trials})
    # the tables' column head: "backbone" while every column is just one
    what = "backbone" if all(_column(t) == str(t["backbone"]) for t in trials) else "configuration"
    grasp = [t for t in trials if task_of(t) != "box"]
    # grasp-sim says which trials servo to the reference instance itself (the rest are unseen
    # instances, the paper's Table II); older or hand-made lines may not: then no split rows
    split = any("same_instance" in t for t in grasp)
    boxes = [t for t in trials if task_of(t) == "box"]

    def cell(ts):
        k, n = sum(bool(t["success"]) for t in ts), len(ts)
        return "-" if n == 0 else f"{k}/{n} ({100 * k / n:.0f}%)"

    def row(*cells) -> str:
        return "| " + " | ".join(cells) + " |"

    md = [row("category", "instance", *backbones), "|---|---|" + "---|" * len(backbones)]
    rows_csv = []
    for cat in sorted({str(t["category"]) for t in grasp}):
        in_cat = [t for t in grasp if str(t["category"]) == cat]
        for inst in sorted({str(t["instance"]) for t in in_cat}):
            ts = [t for t in in_cat if str(t["instance"]) == inst]
            tag = " (reference)" if ts[0].get("same_instance") else ""
            md.append(row(cat, inst + tag, *(cell(_bb(ts, b)) for b in backbones)))
            rows_csv += [("grasp", cat, inst, b, _bb(ts, b)) for b in backbones]
        if split:
            unseen = [t for t in in_cat if not t.get("same_instance")]
            md.append(row(cat, "unseen", *(cell(_bb(unseen, b)) for b in backbones)))
            rows_csv += [("grasp", cat, "unseen", b, _bb(unseen, b)) for b in backbones]
        md.append(row(f"**{cat}**", "all", *(cell(_bb(in_cat, b)) for b in backbones)))
        rows_csv += [("grasp", cat, "all", b, _bb(in_cat, b)) for b in backbones]
    if grasp:
        if split:
            for name, ts in (
                ("same instance", [t for t in grasp if t.get("same_instance")]),
                ("unseen", [t for t in grasp if not t.get("same_instance")]),
            ):
                md.append(row("**all**", name, *(cell(_bb(ts, b)) for b in backbones)))
                rows_csv += [("grasp", "all", name, b, _bb(ts, b)) for b in backbones]
        md.append("| **all** | " + row(*(cell(_bb(grasp, b)) for b in backbones)))
        rows_csv += [("grasp", "all", "all", b, _bb(grasp, b)) for b in backbones]
    else:
        md = ["No grasping trials (only box lifting)."]
    md += ["", "Failure reasons (grasping and box lifting, failed trials):", ""]
    md += [row(what, "task", "failure reason", "count"), "|---|---|---|---|"]
    any_fail = False
    for b in backbones:
        for task in GraspTrialRecord.TASKS:
            reasons = _reasons(_bb([t for t in trials if task_of(t) == task], b))
            for r, c in sorted(reasons.items(), key=lambda x: (-x[1], x[0])):
                md.append(row(b, task_label(task), r, str(c)))
                any_fail = True
    if not any_fail:
        md.append("| - | - | no failures | 0 |")
    md += ["", "Box lifting:", ""]
    if boxes:
        md += [f"| {what} | successes |", "|---|---|"]
        for b in backbones:
            md.append(row(b, cell(_bb(boxes, b))))
            rows_csv.append(("box", "box", "all", b, _bb(boxes, b)))
    else:
        md.append("No box-lifting trials in the logs.")

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        ["task", "category", "instance", "backbone", "trials", "successes", "success_pct"]
        + ["failure_reasons", "configuration"]
    )
    for task, cat, inst, b, ts in rows_csv:
        if not ts:
            continue
        k = sum(bool(t["success"]) for t in ts)
        reasons = "; ".join(f"{r}: {c}" for r, c in sorted(_reasons(ts).items()))
        w.writerow(
            [task_label(task), cat, inst, str(ts[0]["backbone"]), len(ts), k]
            + [csv_num(100 * k / len(ts)), reasons, b]
        )
    return {"md": "\n".join(md), "csv": buf.getvalue()}


def _column(trial: dict) -> str:
    return str(trial.get("_column") or trial["backbone"])


def _bb(trials: list[dict], column: str) -> list[dict]:
    return [t for t in trials if _column(t) == column]


def _reasons(trials: list[dict]) -> dict[str, int]:
    out: dict[str, int] = {}
    for t in trials:
        if not t["success"]:
            r = str(t["failure_reason"] or "unspecified")
            out[r] = out.get(r, 0) + 1
    return out

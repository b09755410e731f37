"""`vitvs report`: the paper's tables and figures from run logs. Reads files only; never simulates.

Inputs (each argument a directory, searched with its subdirectories, or a log file):
    servo-sim run directory   config.json + runs.jsonl / runs-shard<i>of<n>.jsonl + traj/*.npz;
                              each line with at least records.ServoRunRecord.readable()
    grasp-sim trials          trials*.jsonl, one JSON object per trial with at least the
                              fields of records.GraspTrialRecord.readable(); the task read with
                              GraspTrialRecord.task_of (older names and category-only lines too)
    frame-rate logs           frame_rate*.jsonl from commands/frame_rate.py, one line per
                              timed configuration (see that script for the fields)

Rows of Table I: see .inputs (one per configuration; seeds, shards and copies merged).
Statistics: `vitvs_cli.summary.summarize`. Robustness: a truncated last line of a JSONL file
(a job killed mid-write) is skipped with a warning naming the file; any other unreadable line
is an error naming file and line.

Outputs in --out: table1.{md,csv,tex}, precision.{md,csv} (medians, the runs within the
precision target, time per controller stage and the cost of refinement), table2.{md,csv},
grasp_precision.{md,csv} (per Table II column: stops, fingertip and camera error, stages, cost),
frame_rate.{md,csv}, PNG plots
(matplotlib, Agg) and index.md, which shows every table and plot. --with-paper adds the paper's
Table I and II (quoted), table1_vs_paper.{md,csv} and convergence_vs_paper.png.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from .. import __version__
from ..errors import InputFileError, OutputFileError, VitvsUsageError
from ..io import atomic_path, make_folder, naming_output
from ..summary import table2
from .inputs import (
    POOLED_FIELDS,
    _fmt_value,
    _machine,
    alpha_families,
    find_logs,
    group_runs,
    holds_logs,
    read_run_dir,
    read_timings,
    read_trials,
)
from .paper import quoted_table2_md
from .plots import (
    _TrajCache,
    plot_alpha_sweep,
    plot_convergence,
    plot_convergence_vs_paper,
    plot_convergence_vs_rotation,
    plot_end_errors,
    plot_error_vs_iteration,
    plot_frame_rate,
    plot_trajectories,
)
from .tables import (
    frame_rate_tables,
    grasp_precision_table,
    outcomes_table,
    paired_table,
    precision_table,
    table1,
    table1_vs_paper,
)


@dataclass
class ReportResult:
    out: Path
    written: list[Path]
    warnings: list[str]


def _slug(s: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", s.lower()).strip("-")[:60]


def write_report(
    paths: list[Path], out: Path, with_paper: bool = False, sample: int = 5
) -> ReportResult:
    """Read every log under `paths`, write tables, plots and index.md into `out`."""
    if sample < 0:
        raise VitvsUsageError(f"--trajectories must be >= 0, got {sample}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputFileError(out, "--out must be a directory, this is a file")
    if out.is_dir() and holds_logs(out):
        raise InputFileError(out, "--out is a run directory (it holds config.json or run logs)")
    notes: list[str] = []
    found = find_logs(list(paths), exclude=out)
    run_dirs = [read_run_dir(p, notes) for p in found.run_dirs]
    groups = group_runs(run_dirs, notes)
    trials = read_trials(found.trial_files, notes)
    timings = read_timings(found.timing_files, notes)
    if not groups and not trials and not timings:
        where = ", ".join(str(p) for p in (found.run_dirs + found.trial_files + found.timing_files))
        raise InputFileError(where or out, "no finished runs, trials or timings in these logs")
    # everything is drawn into a folder beside --out and moved in only when all of it is
    # written: a report that fails half-way leaves --out as it was (no mix of two reports)
    make_folder(out.parent, out)
    with naming_output(out):
        stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        written, notes = _write_all(
            stage, run_dirs, groups, trials, timings, found, notes, with_paper, sample
        )
        with naming_output(out):
            out.mkdir(exist_ok=True)
        # a folder where a file goes is refused before anything moves (no mix of two reports)
        for f in written:
            if (out / f.name).is_dir():
                raise OutputFileError(out / f.name, "a folder is in the way of this report file")
        with naming_output(out):
            stale = _previous_report_files(out) - {f.name for f in written}
        for f in written:
            with naming_output(out / f.name):
                os.replace(f, out / f.name)
        with naming_output(out):
            for name in sorted(stale):  # the previous report's own files that this one lacks
                (out / name).unlink(missing_ok=True)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return ReportResult(out, [out / f.name for f in written], notes)


def _previous_report_files(out: Path) -> set[str]:
    """The files a previous `report` wrote into `out`: those its index.md links to (a plain
    file name inside `out`), so a new report there leaves none of them beside its own (an old
    paired.md, a trajectory plot of a row no longer among the inputs). Other files stay."""
    index = out / "index.md"
    try:
        text = index.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return set()
    if not text.startswith("# vitvs report"):
        return set()
    names = set(re.findall(r"\]\(([^()/\\\s]+)\)", text))
    return {n for n in names if _REPORT_FILE.fullmatch(n) and (out / n).is_file()}


#: The names of the files `report` writes besides index.md (tables and plots): only these are
#: ever removed from --out, even where a hand-edited index.md links to other files
_REPORT_FILE = re.compile(
    r"(table1|precision|outcomes|paired|table1_vs_paper|table2|grasp_precision|frame_rate)"
    r"\.(md|csv|tex)|[\w.-]+\.png"
)


def _write_all(out, run_dirs, groups, trials, timings, found, notes, with_paper, sample):
    """Every table, plot and index.md of the report into the folder `out`; (files, notes)."""
    written: list[Path] = []
    # what reading the inputs found (partial rows, merged versions, runs counted once): every
    # table file carries it, so a table opened on its own says it too
    read_notes = "".join(f"\n- {n}" for n in notes)
    read_notes = (
        f"\n\nNotes on reading the inputs (index.md has them all):{read_notes}" if notes else ""
    )

    def text(name: str, s: str) -> None:
        with atomic_path(out / name) as tmp:
            tmp.write_text(s if s.endswith("\n") else s + "\n")
        written.append(out / name)

    def tables(name: str, title: str, t: dict, level: str = "##", note: str = "") -> list[str]:
        """Write out/name.md (titled) and out/name.csv from t ({"md", "csv"}); their
        index.md section."""
        text(f"{name}.md", f"# {title}\n\n" + t["md"] + read_notes)
        text(f"{name}.csv", t["csv"])
        files = f"Files: [{name}.md]({name}.md), [{name}.csv]({name}.csv).{note}\n"
        return [f"{level} {title}\n", t["md"], "", files]

    def figure(title: str, name: str, fn, *args) -> list[str]:
        """Draw one plot into out/name; its index.md section."""
        written.append(fn(*args, out / name))
        return [f"### {title}\n", f"![{title}]({name})\n"]

    idx = [
        f"# vitvs report\n\nGenerated by vitvs {__version__} from the logs below; `report` "
        "reads files only and re-ran nothing.\n",
        "## Inputs\n",
        "| kind | path | records |",
        "|---|---|---|",
    ]
    for rd in run_dirs:
        distinct = len({r["run"] for r in rd.records})  # a repeated run line counts once
        again = len(rd.records) - distinct
        idx.append(
            f"| servo-sim | {rd.path} | {distinct} runs"
            + (f" ({again} more line(s) of a run already read, not counted)" if again else "")
            + " |"
        )
    trial_counts = defaultdict(int)
    for t in trials:
        trial_counts[t["_file"]] += 1
    for f in found.trial_files:
        idx.append(f"| grasp-sim trials | {f} | {trial_counts[str(f)]} trials |")
    for f in found.timing_files:
        n = sum(r["_file"] == str(f) for r in timings)
        idx.append(f"| frame-rate timings | {f} | {n} configurations |")
    idx.append("")

    body: list[str] = []
    # Table I and its plots
    if groups:
        t1 = table1(groups, with_paper)
        head = "# Table I: planar-poster servoing benchmark\n\n"
        text("table1.md", head + t1["md"] + read_notes)
        text("table1.csv", t1["csv"])
        text("table1.tex", t1["tex"])
        body += [
            "## Table I: planar-poster servoing benchmark\n",
            t1["md"],
            "",
            "Files: [table1.md](table1.md), [table1.csv](table1.csv), "
            "[table1.tex](table1.tex). One row per configuration (config.json's scene and "
            f"servo settings except {', '.join(POOLED_FIELDS)}, which is pooled).\n",
        ]
        title = "Precision: medians, the target and time per stage"
        body += tables("precision", title, precision_table(groups))
        title = "Outcomes: how the runs stopped, and the perturbation's wrapped share"
        body += tables("outcomes", title, outcomes_table(groups))
        paired = paired_table(groups)
        if paired is not None:
            title = "Paired: run-by-run convergence of rows with the same starts"
            body += tables("paired", title, paired)
        s = t1["summaries"]
        if with_paper:
            title = "Table I: ours beside the paper's"
            body += tables("table1_vs_paper", title, table1_vs_paper(groups, s))
            labels = {g.label: f"{g.label} (n={len(g.records)})" for g in groups}
            body += figure(
                "Convergence per method, ours beside the paper's",
                "convergence_vs_paper.png",
                plot_convergence_vs_paper,
                groups,
                s,
                labels,
            )
        trajs = _TrajCache(notes)
        body += figure(
            "Convergence rate", "convergence.png", plot_convergence, groups, s, with_paper
        )
        body += figure("End-error distributions", "end_errors.png", plot_end_errors, groups)
        # records-only copies (assets/measured) have no traj/: say so instead of empty plots
        has_traj = any(any((Path(d) / "traj").glob("run_*.npz")) for g in groups for d in g.dirs)
        if has_traj:
            body += figure(
                "Errors vs iteration",
                "errors_vs_iteration.png",
                plot_error_vs_iteration,
                groups,
                trajs,
            )
        else:
            body.append(
                "### Errors vs iteration\n\nSkipped, as the camera trajectories: no "
                "traj/run_*.npz beside these runs (run records only, e.g. a copy in "
                "assets/measured).\n"
            )
            for g in groups:
                for r in g.records:
                    trajs.missing[r["_dir"]] += 1
        body += figure(
            "Convergence vs initial rotation error",
            "convergence_vs_rotation.png",
            plot_convergence_vs_rotation,
            groups,
        )
        fams = alpha_families(groups)
        if fams:
            body += figure("α sweep (paper Fig. 5)", "alpha_sweep.png", plot_alpha_sweep, fams, s)
        else:
            alphas = sorted({g.servo.get("alpha") for g in groups}, key=str)
            body.append(
                "### α sweep (paper Fig. 5)\n\nSkipped: no configuration was run at several "
                f"α values (α in the logs: {', '.join(map(_fmt_value, alphas))}).\n"
            )
        for i, g in enumerate(groups if sample > 0 and has_traj else [], 1):
            name = f"trajectories_{i:02d}_{_slug(g.label)}.png"
            title = f"Camera trajectories: {g.label}"
            body += figure(title, name, plot_trajectories, g, trajs, sample)
        trajs.report_missing()
    else:
        body.append(
            "## Table I: planar-poster servoing benchmark\n\nSkipped: no servo-sim run "
            "directories (config.json + runs*.jsonl) among the inputs.\n"
        )
    # Table II
    body.append("## Table II: grasping and box lifting\n")
    if trials:
        t2 = tables("table2", "Table II: grasp successes (successes/trials)", table2(trials))
        body += t2[1:]  # under the section's own heading
        title = "Grasp precision: final grasp-pose error, stops and time per stage"
        body += tables("grasp_precision", title, grasp_precision_table(trials), level="###")
    else:
        body.append("Skipped: no grasp-sim logs (trials.jsonl) among the inputs.\n")
    if with_paper:
        body += ["The paper's Table II (quoted, Scherl et al. 2025):\n", quoted_table2_md(), ""]
    # Frame rate
    body.append("## Frame rate (paper Fig. 4)\n")
    if not timings:
        body.append(
            "No frame-rate logs (frame_rate*.jsonl from commands/frame_rate.sh) among the "
            "inputs; the Fig. 4 plot is skipped.\n"
        )
    machines = sorted({_machine(r) for r in timings})
    for i, m in enumerate(machines, 1):
        name = "frame_rate.png" if len(machines) == 1 else f"frame_rate_{i}.png"
        rs = [r for r in timings if _machine(r) == m]
        body += figure(f"Frame rate on {m}", name, plot_frame_rate, rs, m)
    fr = frame_rate_tables(timings, groups)
    if fr["rows"]:
        text("frame_rate.md", "# Frame rate per configuration\n\n" + fr["md"].lstrip() + read_notes)
        text("frame_rate.csv", fr["csv"])
        body += [
            fr["md"].lstrip(),
            "",
            "Files: [frame_rate.md](frame_rate.md), [frame_rate.csv](frame_rate.csv).\n",
        ]
    notes_md = ["## Notes\n"] + ([f"- {n}" for n in notes] or ["- none"]) + [""]
    text("index.md", "\n".join(idx + notes_md + body))
    written.insert(0, written.pop())  # index.md first
    return written, notes

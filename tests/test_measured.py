"""The stored run records behind the README's measured rows (assets/measured) read back as
report reads them: every directory parses with no note, holds unique run (trial) ids, one
configuration per directory, the schema report needs, and the name it is stored under says
what its config.json says."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from vitvs_cli.report.inputs import find_logs, group_runs, read_run_dir, read_trials

MEASURED = Path(__file__).resolve().parents[1] / "assets" / "measured"
DIRS = sorted(p.parent for p in MEASURED.glob("*/*/config.json"))


def _refine_row(name: str, cfg: dict) -> None:
    """refine/<poster>_<perturbation>_<mode>[_fine][_<score>]: a servo-sim row of
    commands/refine_rows.sh (_fine: with --rotation-fine; _<score>: --rotation-score other
    than the paper's, given after the script)."""
    poster, perturb, mode, *tag = name.split("_")
    score = tag.pop() if tag[-1:] in (["geometric"], ["buddies"]) else "paper"
    assert cfg["servo"]["rotation_score"] == score
    assert tag in ([], ["fine"])
    assert cfg["servo"].get("rotation_fine", False) == (tag == ["fine"])
    assert cfg["controller"]["controller"]["refine"] == mode
    assert (cfg["servo"]["perturb"] or "none") == perturb
    assert (cfg["scene"]["poster_image"] is None) == (poster == "builtin")


def _grasp_refine_row(name: str, cfg: dict) -> None:
    """grasp_refine/<mode>[_<max iterations>][_fine]: grasp-sim on the reference instances
    (_fine: with --rotation-fine)."""
    mode, *cap = name.split("_")
    fine = cap[-1:] == ["fine"]
    cap = cap[:-1] if fine else cap
    assert len(cap) <= 1
    assert cfg["grasp_sim"].get("rotation_fine", False) == fine
    assert cfg["grasp_sim"]["refine"] == mode
    assert cfg["scene"]["control"]["max_iterations"] == int(cap[0] if cap else 400)


def _table1_row(name: str, cfg: dict) -> None:
    """table1/<poster>_<method>-<unperturbed|perturbed-MODE>-<protocol>-<filter>: a servo-sim
    row of commands/table1.sh (its directory name, with the poster in front)."""
    poster, row = name.split("_", 1)
    method, *cond, protocol, texture_filter = row.split("-")
    servo = cfg["servo"]
    assert servo["method"] == method
    assert cond == (["perturbed", servo["perturb"]] if servo["perturb"] else ["unperturbed"])
    assert servo["protocol"] == cfg["protocol"]["protocol"] == protocol
    assert servo["texture_filter"] == texture_filter
    assert (cfg["scene"]["poster_image"] is None) == (poster == "builtin")


def _partial_note(d: Path, cfg: dict, n: int) -> list[str]:
    """The one note a stored directory may give: a row still to be resumed (fewer runs than
    its config.json's poses), said with its count."""
    planned = (cfg.get("poses") or {}).get("n")
    if "grasp_sim" in cfg or planned is None or n >= planned:
        return []
    return [f"{d}: {n} of the {planned} poses finished (a partial row: its figures are over "
            "these runs only)"]  # fmt: skip


#: each collection's naming rule: a new collection says how its names read
COLLECTIONS = {"refine": _refine_row, "grasp_refine": _grasp_refine_row, "table1": _table1_row}


def test_there_are_stored_records():
    assert DIRS, f"no run directories under {MEASURED}"


@pytest.mark.parametrize("d", DIRS, ids=[f"{p.parent.name}/{p.name}" for p in DIRS])
def test_a_stored_run_directory_reads_back(d):
    assert d.parent.name in COLLECTIONS, f"{d.parent}: no naming rule in COLLECTIONS"
    assert not list(d.glob("traj")) and not list(d.glob("rrd"))  # records only
    cfg = json.loads((d / "config.json").read_text())
    notes: list[str] = []
    if "grasp_sim" in cfg:
        files = sorted(d.glob("trials*.jsonl"))
        trials = read_trials(files, notes)
        ids = [t["trial"] for t in trials]
        assert len({t["_column"] for t in trials}) == 1  # one configuration
    else:
        rd = read_run_dir(d, notes)
        ids = [r["run"] for r in rd.records]
        groups = group_runs([rd], notes)
        assert len(groups) == 1 and len(groups[0].records) == len(ids)
    assert notes == _partial_note(d, cfg, len(ids))
    assert ids and len(ids) == len(set(ids))
    COLLECTIONS[d.parent.name](d.name, cfg)


def test_all_stored_rows_merge_in_one_report():
    """Every servo directory is a row of its own, every grasp directory a column of its own."""
    notes: list[str] = []
    found = find_logs([MEASURED])
    groups = group_runs([read_run_dir(p, notes) for p in found.run_dirs], notes)
    columns = {t["_column"] for t in read_trials(found.trial_files, notes)}
    servo = [d for d in DIRS if (d / "runs.jsonl").exists() or list(d.glob("runs-*.jsonl"))]
    assert len(groups) == len(servo) and len(columns) == len(DIRS) - len(servo)
    partial = []
    for d in servo:
        cfg = json.loads((d / "config.json").read_text())
        partial += _partial_note(d, cfg, len(read_run_dir(d, []).records))
    assert notes == partial

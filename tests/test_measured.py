"""The stored run records behind the README's measured rows (assets/measured) read back as
report reads them: every directory parses with no note, holds unique run ids, one
configuration per directory, and the schema report needs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from vitvs_cli.report.inputs import find_logs, group_runs, read_run_dir

MEASURED = Path(__file__).resolve().parents[1] / "assets" / "measured"
DIRS = sorted(p.parent for p in MEASURED.glob("*/*/config.json"))


def test_there_are_stored_records():
    assert DIRS, f"no run directories under {MEASURED}"


@pytest.mark.parametrize("d", DIRS, ids=[f"{p.parent.name}/{p.name}" for p in DIRS])
def test_a_stored_run_directory_reads_back(d):
    notes: list[str] = []
    rd = read_run_dir(d, notes)
    assert notes == []
    ids = [r["run"] for r in rd.records]
    assert ids and len(ids) == len(set(ids))
    groups = group_runs([rd], notes)
    assert len(groups) == 1 and len(groups[0].records) == len(ids)
    assert not list(d.glob("traj")) and not list(d.glob("rrd"))  # records only
    # the directory name says what the row is: <poster>_<perturbation>_<mode>
    poster, perturb, mode = d.name.split("_")
    cfg = json.loads((d / "config.json").read_text())
    assert cfg["controller"]["controller"]["refine"] == mode
    assert (cfg["servo"]["perturb"] or "none") == perturb
    assert (cfg["scene"]["poster_image"] is None) == (poster == "builtin")


def test_all_stored_rows_merge_in_one_report():
    notes: list[str] = []
    found = find_logs([MEASURED])
    groups = group_runs([read_run_dir(p, notes) for p in found.run_dirs], notes)
    assert len(groups) == len(DIRS) and notes == []

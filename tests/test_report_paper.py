"""`vitvs report --with-paper`: the quoted tables equal the paper's; ours line up beside them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_report import csv_rows, groups_of, make_records, make_run_dir

from vitvs_cli.report import PAPER_TABLE1, PAPER_TABLE2, paper_match, row_facts, table1_vs_paper
from vitvs_cli.report.paper import COLUMN_KEYS, SOURCES, quoted_table1_md
from vitvs_cli.sim.servo_run import ServoConfig
from vitvs_cli.summary import summarize, task_label

README = Path(__file__).resolve().parents[1] / "README.md"

# Transcribed once from the sources the README names: row -> (convergence %, end error mm,
# end error deg, APE cm, APE deg, length ratio) as published; "-" = not quoted.
FIXTURE_T1 = {
    "*deep fine-tuning*": None,
    "AEVS (*?), unperturbed": ("-", "-", "-", "-", "-", "-"),
    "PBVS-CNN (*?), unperturbed": ("-", "-", "-", "-", "-", "-"),
    "PBVS-CNN (*?), perturbed": ("-", "-", "-", "-", "-", "-"),
    "DMLVS (*?), unperturbed": ("100.0", "-", "-", "-", "-", "-"),
    "DMLVS (*?), perturbed": ("76.0", "19.29 ± 12.81", "1.92 ± 1.28", "-", "-", "-"),
    "*no fine-tuning*": None,
    "DVS (*?), unperturbed": ("-", "-", "-", "-", "-", "-"),
    "SIFT, unperturbed": ("89.6", "-", "-", "-", "-", "-"),
    "SIFT, perturbed": ("24.0", "-", "-", "-", "-", "-"),
    "ORB, unperturbed": ("98.6", "-", "-", "-", "-", "-"),
    "ORB, perturbed": ("58.4", "-", "-", "-", "-", "-"),
    "AKAZE, unperturbed": ("89.0", "-", "-", "-", "-", "-"),
    "AKAZE, perturbed": ("58.0", "-", "-", "-", "-", "-"),
    "ViT-VS, unperturbed": ("100.0", "-", "-", "-", "-", "-"),
    "ViT-VS, perturbed": ("76.6", "21.54 ± 12.11", "1.83 ± 0.98", "-", "-", "-"),
    "ViT-VS, no rotation compensation, unperturbed": ("83.8", "-", "-", "-", "-", "-"),
    "ViT-VS, no rotation compensation, perturbed": ("57.2", "-", "-", "-", "-", "-"),
}
FIXTURE_T2 = {
    ("grasp", "shoe"): "10/10",
    ("grasp", "mug"): "9/10",
    ("grasp", "toy car"): "8/10",
    ("grasp", "all"): "27/30",
    ("box_lifting", "box"): "20/20",
}
SUFFIX = " (paper, quoted)"


def readme_tables() -> list[list[list[str]]]:
    """The markdown tables of the README's section "The paper's Table I", as rows of cells."""
    text = README.read_text()
    start = text.index("## The paper's Table I")
    section = text[start : text.index("\n## ", start + 1)]
    tables, cur = [], []
    for line in section.splitlines():
        if line.startswith("|"):
            if not line.startswith("|---"):
                cur.append([c.strip() for c in line.strip().strip("|").split("|")])
        elif cur:
            tables.append(cur)
            cur = []
    if cur:
        tables.append(cur)
    return tables


def test_code_equals_the_transcribed_table_cell_by_cell():
    rows = [k for k, v in FIXTURE_T1.items() if v is not None]
    assert [r.label.removesuffix(SUFFIX) for r in PAPER_TABLE1] == rows
    for r in PAPER_TABLE1:
        expected = FIXTURE_T1[r.label.removesuffix(SUFFIX)]
        for key, want in zip(COLUMN_KEYS, expected, strict=True):
            assert r.text(key) == want, (r.label, key)
            if want != "-":
                assert r.source(key) in SOURCES, (r.label, key)  # every quoted cell has a source
                mean = float(want.split("±")[0])
                assert r.cell(key)[0] == pytest.approx(mean)
            else:
                assert r.cell(key) is None


def test_readme_table_equals_the_transcribed_table_cell_by_cell():
    t1, t2 = readme_tables()
    assert t1[0][0] == "row" and len(t1[0]) == 1 + len(COLUMN_KEYS)
    body = t1[1:]
    assert [c[0].removesuffix(SUFFIX) for c in body] == list(FIXTURE_T1)
    for cells in body:
        expected = FIXTURE_T1[cells[0].removesuffix(SUFFIX)]
        if expected is None:  # a section header: no cells
            assert cells[1:] == [""] * len(COLUMN_KEYS)
        else:
            assert tuple(cells[1:]) == expected, cells[0]
    got = {(c[0], c[1]): c[2].split(" ")[0] for c in t2[1:]}
    assert got == FIXTURE_T2
    # and the README shows exactly what the report writes
    section = README.read_text()
    assert quoted_table1_md() in section


def test_table2_quoted_equals_the_transcribed_table():
    got = {(task_label(task), cat): f"{k}/{n}" for task, cat, k, n in PAPER_TABLE2}
    assert got == FIXTURE_T2


@pytest.mark.parametrize(
    "servo,expected",
    [
        ({"method": "orb", "perturb": None}, "ORB, unperturbed"),
        ({"method": "orb", "perturb": "authors"}, "ORB, perturbed"),
        ({"method": "sift", "perturb": "clipped"}, "SIFT, perturbed"),
        ({"method": "dvs", "perturb": None}, "DVS (*?), unperturbed"),
        (
            {"method": "vitvs", "backbone": "dinov2_vits14", "rotation_compensation": True},
            "ViT-VS, unperturbed",
        ),
        (
            {"method": "vitvs", "backbone": "dinov2_vits14", "perturb": "authors"},
            "ViT-VS, perturbed",
        ),
        (
            {"method": "vitvs", "backbone": "dinov2_vits14", "rotation_compensation": False},
            "ViT-VS, no rotation compensation, unperturbed",
        ),
        (  # without compensation neither the score nor the fine roll runs
            {
                **{"method": "vitvs", "backbone": "dinov2_vits14", "rotation_score": "geometric"},
                "rotation_compensation": False,
            },
            "ViT-VS, no rotation compensation, unperturbed",
        ),
        (
            {
                "method": "vitvs",
                "backbone": "dinov2_vits14",
                "rotation_score": "paper",
                "rotation_fine": False,
                "refine": "none",
            },
            "ViT-VS, unperturbed",
        ),
    ],
)
def test_a_measured_row_lines_up_with_its_paper_row(servo, expected):
    row, why = paper_match(servo)
    assert row is not None and why == ""
    assert row.label == expected + SUFFIX


#: servo-sim's DINOv2 row as it runs today unless told otherwise about rotation
_DINO = {"method": "vitvs", "backbone": "dinov2_vits14", "refine": "none"}


@pytest.mark.parametrize(
    "servo,why",
    [
        ({"method": "vitvs", "backbone": "dense-sift"}, "backbone dense-sift"),
        ({"method": "vitvs", "backbone": "dinov2_vits14", "refine": "photometric"}, "refine"),
        ({"method": "pbvs"}, "ideal PBVS"),
        ({"method": "dvs", "perturb": "authors"}, "dvs, perturbed"),
        ({**_DINO, "rotation_score": "geometric"}, "rotation score geometric"),
        ({**_DINO, "rotation_score": "paper", "rotation_fine": True}, "fine roll"),
    ],
)
def test_rows_without_a_paper_counterpart_say_so(servo, why):
    row, note = paper_match(servo)
    assert row is None
    assert note.startswith("no paper counterpart") and why in note


def _dir_with(tmp_path, name, cfg, servo_extra=None, scene_extra=None, rows=None):
    d = make_run_dir(tmp_path / name, cfg, make_records(cfg) if rows is None else rows)
    config = json.loads((d / "config.json").read_text())
    config["servo"].update(servo_extra or {})
    config["scene"].update(scene_extra or {})
    (d / "config.json").write_text(json.dumps(config))
    return d


def test_rows_of_different_protocols_never_share_a_line(tmp_path):
    orb = ServoConfig(method="orb")
    _dir_with(tmp_path, "authors", orb, {"protocol": "authors", "texture_filter": "linear"})
    _dir_with(tmp_path, "strict", orb, {"protocol": "strict", "texture_filter": "area"})
    old = _dir_with(tmp_path, "old", orb, rows=make_records(orb)[:2])
    config = json.loads((old / "config.json").read_text())
    for key in ("protocol", "texture_filter"):  # a log from before these fields existed
        del config["servo"][key]
    (old / "config.json").write_text(json.dumps(config))
    groups, _ = groups_of(tmp_path)
    summaries = {g.label: summarize(g.records) for g in groups}
    t = table1_vs_paper(groups, summaries)
    rows = csv_rows(t["csv"])
    assert len(rows) == len(groups) == 3
    assert sorted(r["protocol"] for r in rows) == ["-", "authors", "strict"]
    assert len({r["label"] for r in rows}) == 3  # the labels tell the rows apart
    for r in rows:
        assert r["paper_row"] == "ORB, unperturbed" + SUFFIX
        assert float(r["convergence_pct_paper_mean"]) == pytest.approx(98.6)
    by = {r["protocol"]: r for r in rows}
    assert (by["authors"]["texture_filter"], by["strict"]["texture_filter"]) == ("linear", "area")
    assert by["-"]["texture_filter"] == "-" and by["-"]["n"] == "2"
    # 3 of 4 runs converged (test_report.ROWS): 75.0 - 98.6
    assert float(by["strict"]["convergence_pct_diff"]) == pytest.approx(75.0 - 98.6)
    assert by["strict"]["end_error_mm_diff"] == ""  # the paper's cell is not quoted
    md = t["md"].splitlines()
    head = [c.strip() for c in md[0].strip("|").split("|")]
    assert head[:7] == [
        *("measured row", "protocol", "poster", "texture filter", "backbone", "runs", "paper row")
    ]
    md_rows = [[c.strip() for c in line.strip("|").split("|")] for line in md[2:5]]
    assert all(len(cells) == len(head) for cells in md_rows)
    # one measured row per line, its own protocol and filter in their columns
    assert sorted((c[0], c[1], c[3]) for c in md_rows) == sorted(
        (r["label"], r["protocol"], r["texture_filter"]) for r in rows
    )
    assert not md[5].startswith("|")  # three rows, then the note


def test_row_facts_read_the_servo_then_the_scene_section_and_dash_what_is_missing(tmp_path):
    vit = ServoConfig(method="vitvs", backbone="dense-sift")
    _dir_with(tmp_path, "a", vit, {"protocol": "strict"}, {"poster_image": "/x/coffee.png"})
    (g,), _ = groups_of(tmp_path)
    assert row_facts(g) == {
        "protocol": "strict",
        "poster": "coffee.png",
        "texture_filter": "bilinear",
        "backbone": "dense-sift",
        "n": "4",
    }


def test_measured_perturbed_row_diff_against_quoted_end_error(tmp_path):
    vit = ServoConfig(
        method="vitvs",
        backbone="dinov2_vits14",
        perturb="authors",
        refine="none",
        rotation_fine=False,
        rotation_score="paper",
    )  # the paper's method
    _dir_with(tmp_path, "v", vit)
    groups, _ = groups_of(tmp_path)
    t = table1_vs_paper(groups, {g.label: summarize(g.records) for g in groups})
    (r,) = csv_rows(t["csv"])
    assert r["paper_row"] == "ViT-VS, perturbed" + SUFFIX
    # converged end errors of test_report.ROWS: 1, 3, 2 mm -> mean 2.0; paper 21.54
    assert float(r["end_error_mm_diff"]) == pytest.approx(2.0 - 21.54)
    assert float(r["end_error_mm_paper_std"]) == pytest.approx(12.11)
    assert "21.54 ± 12.11" in t["md"]

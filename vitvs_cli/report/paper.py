"""The paper's published numbers (Scherl et al. 2025, arXiv 2503.04545), quoted, not reproduced.

Table I (planar-poster benchmark, 500 initial poses) and Table II (grasping per category, box
lifting). Every cell is either the text as published, with the SOURCES key it was taken from,
or "-": a number that could not be checked against a source is left out, never guessed. The README's
section "The paper's Table I" shows the same table; tests/test_report_paper.py checks the two
cell by cell against a fixture transcribed once.

Columns of Table I (mean, std as published): convergence (% of the runs), end error (mm, deg),
APE (cm, deg), trajectory length ratio; the paper's section headers split its rows into
"deep fine-tuning" and "no fine-tuning"; rows marked * are reported from Felton et al. 2023.

Matching a measured row to a paper row (`paper_match`): same method, same perturbation
(unperturbed vs any perturbation mode), same rotation compensation, and for ViT-VS the paper's
backbone (dinov2_vits14), its rotation score and no fine roll. dense-sift, refine modes, other
backbones and rotation scores, the fine roll and our ideal PBVS have no counterpart in the
paper; `paper_match` says why.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..summary import task_label

PAPER_RUNS = 500
PAPER_SOURCE = "paper (Scherl et al. 2025), quoted"
PAPER_BACKBONE = "dinov2_vits14"
SECTIONS = ("deep fine-tuning", "no fine-tuning")
#: Table I columns: key, header, unit.
COLUMNS = (
    ("convergence_pct", "convergence", "%"),
    ("end_error_mm", "end error", "mm"),
    ("end_error_deg", "end error", "deg"),
    ("ape_cm", "APE", "cm"),
    ("ape_deg", "APE", "deg"),
    ("length_ratio", "length ratio", ""),
)
COLUMN_KEYS = tuple(k for k, _, _ in COLUMNS)

#: where the quoted cells come from (key -> source text). "note" is a secondary source: a public
#: reading note of the paper (arXiv 2503.04545v1) that quotes its numbers with page references;
#: "vitvs<=0.1" cells were quoted by this project before issue 15 and not re-checked here.
SOURCES = {
    "page": "the authors' project page (docs/index.html of github.com/AlessandroScherl/ViT-VS): "
    "'Convergence Rate (Unperturbed/Perturbed) ViT-VS (ours) 100.0% / 76.6%, Deep "
    "Learning-based 100.0% / 76.0%'; grasping Shoe 10/10, Mug 9/10, Toy Car 8/10, Overall "
    "27/30; industrial box manipulation 100% success rate (n = 20)",
    "note": "a public reading note of arXiv 2503.04545v1 (citekey Scherl2025vit), quoting the "
    "paper with page numbers: ViT-VS 100% unperturbed 'on par with DMLVS' (p. 5), perturbed "
    "76.6% vs 76.0 for DMLVS (p. 6); ORB 98.6 / 58.4 (p. 6); perturbed end error ViT-VS 21.54 "
    "± 12.11 and 1.83 ± 0.98°, DMLVS 19.29 ± 12.81 and 1.92 ± 1.28° (p. 5; Table I's unit mm); "
    "no rotation compensation 83.8% unperturbed, 57.2% perturbed (p. 5)",
    "vitvs<=0.1": "quoted by vitvs report before issue 15; not re-checked against the paper here",
}

Cell = tuple[float, float | None] | None  # (mean, std or None) as published, None = not quoted


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's Table I.

    method: our method name for this row ("sift", "orb", "akaze", "vitvs", "dvs") or None when
    vitvs has no implementation of it. felton: True = marked * (reported from Felton et al.
    2023), False = the authors' own runs, None = not verified.
    cells: (key, the cell as published, SOURCES key) per quoted cell; a column not listed is
    not quoted.
    """

    section: str
    name: str
    method: str | None
    perturbed: bool
    rotation_compensation: bool = True
    felton: bool | None = None
    cells: tuple[tuple[str, str, str], ...] = ()

    def text(self, key: str) -> str:
        """The cell as published ("21.54 ± 12.11", "76.6"), "-" when not quoted."""
        return next((t for k, t, _ in self.cells if k == key), "-")

    def cell(self, key: str) -> Cell:
        """(mean, std or None) of the published cell, None when not quoted."""
        t = self.text(key)
        if t == "-":
            return None
        parts = [float(x) for x in t.split("±")]
        return (parts[0], parts[1] if len(parts) > 1 else None)

    def source(self, key: str) -> str | None:
        return next((src for k, _, src in self.cells if k == key), None)

    @property
    def label(self) -> str:
        star = {True: "*", False: "", None: " (*?)"}[self.felton]
        rot = "" if self.rotation_compensation else ", no rotation compensation"
        pert = "perturbed" if self.perturbed else "unperturbed"
        return f"{self.name}{star}{rot}, {pert} (paper, quoted)"


def _conv(v: str, src: str) -> tuple[str, str, str]:
    return ("convergence_pct", v, src)


_DEEP, _NONE = SECTIONS
#: Table I as far as it could be verified: the rows issue 15 names and the no-rotation-
#: compensation rows of the paper's text, in the paper's two sections. Which section a learned
#: method sits in, the row order, and the * of rows not run by the authors' code follow the
#: paper's description of the methods, not a check of the table itself (see the README).
PAPER_TABLE1: tuple[PaperRow, ...] = (
    PaperRow(_DEEP, "AEVS", None, False),
    PaperRow(_DEEP, "PBVS-CNN", None, False),
    PaperRow(_DEEP, "PBVS-CNN", None, True),
    PaperRow(_DEEP, "DMLVS", None, False, cells=(_conv("100.0", "page"),)),
    PaperRow(
        _DEEP,
        "DMLVS",
        None,
        True,
        cells=(
            _conv("76.0", "page"),
            ("end_error_mm", "19.29 ± 12.81", "note"),
            ("end_error_deg", "1.92 ± 1.28", "note"),
        ),
    ),
    PaperRow(_NONE, "DVS", "dvs", False),
    PaperRow(_NONE, "SIFT", "sift", False, True, False, (_conv("89.6", "vitvs<=0.1"),)),
    PaperRow(_NONE, "SIFT", "sift", True, True, False, (_conv("24.0", "vitvs<=0.1"),)),
    PaperRow(_NONE, "ORB", "orb", False, True, False, (_conv("98.6", "note"),)),
    PaperRow(_NONE, "ORB", "orb", True, True, False, (_conv("58.4", "note"),)),
    PaperRow(_NONE, "AKAZE", "akaze", False, True, False, (_conv("89.0", "vitvs<=0.1"),)),
    PaperRow(_NONE, "AKAZE", "akaze", True, True, False, (_conv("58.0", "vitvs<=0.1"),)),
    PaperRow(_NONE, "ViT-VS", "vitvs", False, True, False, (_conv("100.0", "page"),)),
    PaperRow(
        _NONE,
        "ViT-VS",
        "vitvs",
        True,
        True,
        False,
        (
            _conv("76.6", "page"),
            ("end_error_mm", "21.54 ± 12.11", "note"),
            ("end_error_deg", "1.83 ± 0.98", "note"),
        ),
    ),
    PaperRow(_NONE, "ViT-VS", "vitvs", False, False, False, (_conv("83.8", "note"),)),
    PaperRow(_NONE, "ViT-VS", "vitvs", True, False, False, (_conv("57.2", "note"),)),
)

#: Table II as published (task as records name it, category, successes, trials): grasping per
#: category, box lifting (shown as summary.task_label names the task).
PAPER_TABLE2 = (
    ("grasp", "shoe", 10, 10),
    ("grasp", "mug", 9, 10),
    ("grasp", "toy car", 8, 10),
    ("grasp", "all", 27, 30),
    ("box", "box", 20, 20),
)
PAPER_TABLE2_SOURCE = "page"

PAPER_NOTE = (
    f"Rows marked (paper, quoted) are the published values of Scherl et al. 2025 "
    f"({PAPER_RUNS} initial poses), quoted, not reproduced; '-' = a cell not verified against "
    "the paper's text, so not quoted (the README's section \"The paper's Table I\" names the "
    "source of every quoted cell). * = reported in the paper from Felton et al. 2023; "
    "(*?) = not verified whether the row carries the *."
)


def fmt_cell(c: Cell, fmt: str = ".1f") -> str:
    """'m ± s', 'm' (no std published) or '-' (not quoted)."""
    if c is None:
        return "-"
    m, s = c
    return f"{m:{fmt}}" if s is None else f"{m:{fmt}} ± {s:{fmt}}"


def quoted_table1_md() -> str:
    """The paper's Table I as a markdown table, section headers as rows (the README's text)."""
    head = "| row | " + " | ".join(f"{h} ({u})" if u else h for _, h, u in COLUMNS) + " |"
    out = [head, "|---|" + "---|" * len(COLUMNS)]
    for sec in SECTIONS:
        out.append(f"| *{sec}* |" + " |" * len(COLUMNS))
        for r in PAPER_TABLE1:
            if r.section == sec:
                cells = [r.text(k) for k in COLUMN_KEYS]
                out.append(f"| {r.label} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def quoted_table2_md() -> str:
    out = ["| task | category | successes (paper, quoted) |", "|---|---|---|"]
    for task, cat, k, n in PAPER_TABLE2:
        out.append(f"| {task_label(task)} | {cat} | {k}/{n} ({100 * k / n:.0f}%) |")
    return "\n".join(out)


def paper_match(servo: dict) -> tuple[PaperRow | None, str]:
    """(the paper row a measured configuration compares with, or None; why not when None)."""
    method = servo.get("method")
    refine = servo.get("refine")
    if refine not in (None, False, "none", "off"):
        return None, f"no paper counterpart (refine mode {refine})"
    if method == "pbvs":
        return None, "no paper counterpart (ideal PBVS with the true pose)"
    if method == "vitvs" and servo.get("backbone") != PAPER_BACKBONE:
        return (
            None,
            f"no paper counterpart (backbone {servo.get('backbone')}; paper: DINOv2 ViT-S/14)",
        )
    perturbed = bool(servo.get("perturb"))
    rot = bool(servo.get("rotation_compensation", True)) if method == "vitvs" else True
    if method == "vitvs" and rot:  # the paper rolls by quarter turns chosen by its own score
        score = servo.get("rotation_score")
        if score not in (None, "paper"):
            return None, f"no paper counterpart (rotation score {score}; paper: mean similarity)"
        if servo.get("rotation_fine"):
            return None, "no paper counterpart (fine roll; paper: quarter turns only)"
    for r in PAPER_TABLE1:
        if r.method == method and r.perturbed == perturbed and r.rotation_compensation == rot:
            return r, ""
    return None, f"no paper counterpart ({method}, {'perturbed' if perturbed else 'unperturbed'})"

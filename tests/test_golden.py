"""Golden records: the same seeds give the same run records, before and after a refactor.

tests/data/golden/<case>.jsonl holds the records that servo-sim and grasp-sim wrote for a few
short runs per method (servo-sim under --protocol strict, plus two --protocol authors cases;
dense-sift with the paper's method, --refine none --no-rotation-fine --rotation-score paper,
and once with the defaults, --refine local, the fine roll and the geometric score; timings
and other machine-dependent keys dropped).
The test re-runs each case through the CLI and compares the records. Every key, string, integer,
flag and list length must be equal. Floats depend on the machine: the last bits move between
CPUs and library builds (the SIMD paths of torch, OpenCV and numpy: on an AMD EPYC with AVX2 the
float32 similarities differ from the machine that first wrote them in the 7th digit, and 300
servo steps grow that to 2 % of an end error, 5 % of a fingertip error, with every stop,
iteration count and verdict the same). So MACHINE.json records where the goldens were written
(CPU name and family/model/stepping, torch's CPU capability, library versions): on that
machine floats must agree to EXACT_TOL (relative), elsewhere to OTHER_MACHINE_TOL -- a change
of behaviour still moves a count, a stop or a float by more. A deliberate change of behaviour
regenerates them:

    PYTHONPATH=. OMP_NUM_THREADS=1 python tests/test_golden.py

and the diff of tests/data/golden/ shows what changed.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

GOLDEN = Path(__file__).parent / "data" / "golden"

_SERVO = [
    "servo-sim",
    "--protocol",
    "strict",
    "--poses",
    "2",
    "--max-iterations",
    "40",
    "--record",
    "none",
]
#: --protocol authors: no stop before iteration 300, so one pose each at the 300 limit.
_AUTHORS = ["servo-sim", "--protocol", "authors", "--poses", "1", "--max-iterations", "300"]
_AUTHORS += ["--record", "none"]
#: The paper's method (--refine none, quarter turns only, the paper's score) in the dense-sift
#: cases; "_local": the defaults (refine local, fine roll, the geometric score). grasp-sim's
#: case leaves the score out: its default is the paper's (GRASP_ROTATION_SCORE).
_GRASP_PAPER = ["--backbone", "dense-sift", "--refine", "none", "--no-rotation-fine"]
_PAPER = [*_GRASP_PAPER, "--rotation-score", "paper"]
CASES: dict[str, list[str]] = {
    "servo_orb_authors": [*_AUTHORS, "--method", "orb"],
    "servo_dense_sift_authors": [*_AUTHORS, *_PAPER],
    "servo_dense_sift": [*_SERVO, *_PAPER],
    "servo_dense_sift_local": [*_SERVO, "--backbone", "dense-sift"],
    "servo_dense_sift_perturbed": [*_SERVO, *_PAPER, "--perturb", "authors"],
    "servo_dense_sift_no_rot": [*_SERVO, *_PAPER, "--no-rotation-compensation"],
    "servo_sift": [*_SERVO, "--method", "sift"],
    "servo_orb": [*_SERVO, "--method", "orb"],
    "servo_akaze": [*_SERVO, "--method", "akaze"],
    "servo_dvs": [*_SERVO, "--method", "dvs"],
    "servo_pbvs": [*_SERVO, "--method", "pbvs"],
    "grasp_dense_sift": [
        "grasp-sim",
        *_GRASP_PAPER,
        "--trials",
        "1",
        "--categories",
        "mug",
        "--instances",
        "mug,mug_black",
        "--max-iterations",
        "60",
        "--renderer",
        "tiny",
        "--record",
        "none",
    ],
}

MACHINE_FILE = GOLDEN / "MACHINE.json"
#: Relative tolerances of float values (see the module docstring); the rest compares exactly.
EXACT_TOL = 1e-9
OTHER_MACHINE_TOL = 0.1


def machine() -> dict:
    """What decides the last bits of the goldens' floats on this machine."""
    import platform

    import cv2
    import numpy as np
    import scipy
    import torch

    cpu = platform.processor() or platform.machine()
    info: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo") as f:
            for ln in f:
                if not ln.strip():
                    break  # the first processor's block
                k, _, v = ln.partition(":")
                info.setdefault(k.strip(), v.strip())
    except OSError:
        pass
    # a virtual machine's model name alone ("AMD EPYC") does not tell two CPU generations
    # apart: family, model and stepping do (on another generation the grasp case's physics
    # ended 1.3% off its goldens, with every servo float equal)
    return {
        "cpu": info.get("model name", cpu),
        "cpu_id": "/".join(info.get(k, "?") for k in ("cpu family", "model", "stepping")),
        "arch": platform.machine(),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "opencv": cv2.__version__,
    }


def float_tolerance() -> float:
    written = json.loads(MACHINE_FILE.read_text()) if MACHINE_FILE.exists() else None
    return EXACT_TOL if written == machine() else OTHER_MACHINE_TOL


def differences(got, want, rel_tol: float = EXACT_TOL, path: str = "") -> list[str]:
    """Where `got` differs from `want`: "path: got != want" per differing leaf (floats within
    rel_tol agree)."""
    if isinstance(want, dict) and isinstance(got, dict):
        if set(got) != set(want):
            return [f"{path}: keys {sorted(set(got) ^ set(want))} differ"]
        return [d for k in want for d in differences(got[k], want[k], rel_tol, f"{path}.{k}")]
    if isinstance(want, list) and isinstance(got, list):
        if len(got) != len(want):
            return [f"{path}: {len(got)} items != {len(want)}"]
        return [
            d
            for i, (g, w) in enumerate(zip(got, want, strict=True))
            for d in differences(g, w, rel_tol, f"{path}[{i}]")
        ]
    if isinstance(want, float) and isinstance(got, float) and type(got) is type(want):
        if got == want or math.isclose(got, want, rel_tol=rel_tol, abs_tol=1e-12):
            return []
    elif type(got) is type(want) and got == want:
        return []
    return [f"{path}: {got!r} != {want!r}"]


#: Keys whose values depend on the machine (timings), dropped before comparing.
_MACHINE_KEYS = ("time_per_iteration_ms", "rotation_compensation_ms", "wall_time_s", "seconds")


def clean(obj):
    if isinstance(obj, dict):
        return {k: clean(v) for k, v in obj.items() if k not in _MACHINE_KEYS}
    if isinstance(obj, list):
        return [clean(v) for v in obj]
    return obj


def run_case(name: str, out: Path) -> list[dict]:
    """Run one case into `out` through the CLI; its records, sorted and cleaned."""
    from vitvs_cli.cli import main

    argv = [*CASES[name], "--out", str(out), "--no-progress"]
    try:
        main(argv)
    except SystemExit as e:
        if e.code != 0:
            raise RuntimeError(f"vitvs {' '.join(argv)} exited with {e.code}") from None
    recs = [json.loads(line) for f in sorted(out.glob("*.jsonl")) for line in f.open()]
    recs.sort(key=lambda r: r.get("run", r.get("trial")))
    return [clean(r) for r in recs]


def read_golden(name: str) -> list[dict]:
    return [json.loads(line) for line in (GOLDEN / f"{name}.jsonl").open()]


@pytest.mark.parametrize("name", sorted(CASES))
def test_records_equal_the_golden_ones(name, tmp_path, capsys):
    if name.startswith("grasp"):
        pytest.importorskip("pybullet")
        import torch

        threads = torch.get_num_threads()
        try:
            got = run_case(name, tmp_path / name)
        finally:
            torch.set_num_threads(threads)
    else:
        got = run_case(name, tmp_path / name)
    capsys.readouterr()
    want = read_golden(name)
    assert len(got) == len(want)
    tol = float_tolerance()
    for g, w in zip(got, want, strict=True):
        diff = differences(g, w, tol)
        assert not diff, f"{len(diff)} differences (float tolerance {tol:g}): {diff[:8]}"


def test_differences_see_counts_flags_and_floats_beyond_the_tolerance():
    want = {"iterations": 40, "converged": True, "end_error_mm": 2.0, "pairs": [1, 2]}
    assert differences(dict(want), want) == []
    assert differences({**want, "end_error_mm": 2.0 * (1 + 1e-12)}, want) == []
    assert differences({**want, "end_error_mm": 2.1}, want) == [".end_error_mm: 2.1 != 2.0"]
    assert differences({**want, "end_error_mm": 2.1}, want, 0.1) == []
    assert differences({**want, "iterations": 41}, want, 0.1) == [".iterations: 41 != 40"]
    assert differences({**want, "converged": 1}, want, 0.1)  # a flag is not an integer
    assert differences({**want, "pairs": [1]}, want, 0.1) == [".pairs: 1 items != 2"]
    assert differences({"iterations": 40}, want) == [
        ": keys ['converged', 'end_error_mm', 'pairs'] differ"
    ]


def _write_all(names) -> None:
    import tempfile

    GOLDEN.mkdir(parents=True, exist_ok=True)
    for name in names:
        with tempfile.TemporaryDirectory() as tmp:
            recs = run_case(name, Path(tmp) / name)
        text = "".join(json.dumps(r) + "\n" for r in recs)
        (GOLDEN / f"{name}.jsonl").write_text(text)
        print(f"wrote {GOLDEN / name}.jsonl ({len(recs)} records)")
    MACHINE_FILE.write_text(json.dumps(machine(), indent=2) + "\n")
    print(f"wrote {MACHINE_FILE}")


if __name__ == "__main__":
    _write_all(sys.argv[1:] or sorted(CASES))

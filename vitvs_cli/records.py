"""The record schemas: one JSON line per finished servo-sim run or grasp-sim trial.

Written by the runner (vitvs_cli/runs.py) into runs*.jsonl / trials*.jsonl; read by report.
This module imports nothing of the simulators, so a reader of the logs needs only it.
Units are in the names (_m, _mm, _deg, _cm, _ms, _s). `SCHEMA_VERSION` of each class is
written to config.json ("records") and changes whenever a field changes meaning or goes.
Optional fields (OPTIONAL) are left out of the line when None.

READABLE of each class is the readable subset: the fields a reader (`vitvs report`) needs in
every line. Older or hand-made records may lack the rest; the simulators always write them all.
Each class's ID, OK, OPTIONAL and READABLE are checked against its fields at import.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from .config import is_finite_number
from .errors import InputFileError


class Record:
    """Base of the record classes: the schema as class constants, the line as fields."""

    KIND: ClassVar[str]
    SCHEMA_VERSION: ClassVar[int]
    ID: ClassVar[str]  # the field that numbers the items ("run", "trial")
    OK: ClassVar[str]  # the field that says the item succeeded
    OPTIONAL: ClassVar[tuple[str, ...]] = ()
    READABLE: ClassVar[tuple[str, ...]]  # the fields a reader needs (a subset of fields())

    def __getitem__(self, key: str):
        """record["converged"] reads like the JSON line does."""
        if key not in self.fields():
            raise KeyError(key)
        return getattr(self, key)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for k in self.OPTIONAL:
            if d[k] is None:
                del d[k]
        return d

    @classmethod
    def fields(cls) -> tuple[str, ...]:
        """Every field name, in the order of the line."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def required(cls) -> tuple[str, ...]:
        """The fields every line has."""
        return tuple(n for n in cls.fields() if n not in cls.OPTIONAL)

    @classmethod
    def readable(cls) -> tuple[str, ...]:
        """The readable subset, in the order of the line: the fields every line read back
        must have (older or hand-made lines may lack the others)."""
        return tuple(n for n in cls.fields() if n in cls.READABLE)

    @classmethod
    def schema(cls) -> dict:
        """For config.json: which records the directory holds."""
        return {"kind": cls.KIND, "version": cls.SCHEMA_VERSION}

    # Reading a line back: InputFileError naming file and line, never a KeyError later
    @classmethod
    def require_readable(cls, path: Path, lineno: int, obj: dict) -> None:
        """The line has the readable subset of the fields (readable())."""
        missing = [n for n in cls.readable() if n not in obj]
        if missing:
            raise InputFileError(
                path, f"line {lineno}: not a {cls.KIND} record (missing {', '.join(missing)})"
            )

    @classmethod
    def check_line(cls, path: Path, lineno: int, obj: dict) -> None:
        """A line read back from a log: the readable fields, an integer id (ID) >= 0, a
        true/false outcome (OK), and the values a reader uses of the right type
        (check_values)."""
        cls.require_readable(path, lineno, obj)
        problems = []
        v = obj[cls.ID]
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            problems.append(f"{cls.ID!r} must be an integer >= 0, got {v!r}")
        if not isinstance(obj[cls.OK], bool):
            problems.append(f"{cls.OK!r} must be true or false, got {obj[cls.OK]!r}")
        if problems:
            raise InputFileError(path, f"line {lineno}: not a valid record ({'; '.join(problems)})")
        cls.check_values(path, lineno, obj)

    @classmethod
    def check_values(cls, path: Path, lineno: int, obj: dict) -> None:
        """The types of the values a reader uses (none beyond ID and OK here)."""


def rotation_record(result, **extra) -> dict:
    """A rotation.RotationResult as records store it: `extra` (e.g. how it was done, the ideal
    angle), then RotationResult.to_dict() -- the angle, whether it was decided, and per
    candidate angle ("%g" keys: "0", "90", "-90", ...) the score, the pairs and the margin,
    non-finite numbers as null."""
    return {**extra, **result.to_dict()}


#: Why a servo-sim run stopped (ServoRunRecord.stop_reason): the velocity-trend or settle
#: rule, the iteration cap, too few pairs for too long, the divergence abort.
STOP_REASONS = ("settled", "max_iterations", "lost", "diverged")


#: what every servoing record measures: the iterations and the start and end errors
_SERVO_MEASURES = (
    "iterations",
    "initial_error_m",
    "initial_error_deg",
    "end_error_mm",
    "end_error_deg",
)


@dataclass
class ServoRunRecord(Record):
    """One servo-sim run (see vitvs_cli/sim/metrics.py for the metrics).

    rotation: rotation_record() of rotation compensation, or None without it: "how" (camera roll
    or image rotation), "ideal_deg" (geometry.closest_roll_deg of the start pose: the roll that
    best undoes it) and "error_deg" (|chosen - ideal| wrapped; over 45: not the nearest quarter
    turn), then the result; with --rotation-fine its "fine" (the fitted residual and whether
    it was kept), "roll_deg" (the roll applied) and "roll_error_deg" (|roll_deg - ideal|
    wrapped); with --rotation-recheck its "rechecks" hold {mode, armed, events}
    (iteration, scores, roll).
    perturb_seed / perturb_texture: the per-run seed (--protocol strict) or the authors' 1-based
    texture number (--protocol authors) of a perturbed run; perturb_wrapped_fraction: the share
    of the texture's texels that the 8-bit cast wrapped (or clipped). None when unperturbed.
    refine: refine.RefineTally.to_dict() (steps per hand-over status, the first refined step,
    the last status) with --refine other than none; None (left out) without refinement.
    rolled_start_error_m / _deg: with rotation compensation, the errors of the start after
    its roll, before any control step; `--protocol authors` judges convergence against these
    (the authors take the initial errors after find_and_set_best_pose), `strict` against
    initial_error_* (the sampled pose). None (left out) without rotation compensation.
    lowest_error_mm / _deg: the smallest translation and rotation error (each on its own)
    after any control step, as the authors' scripts log them and their evaluation reports them
    as the end error of the converged runs (sim/metrics.run_metrics); None (left out) for a
    run without a step. Written since 2026-12-21.
    time_per_iteration_ms: stage -> mean milliseconds per iteration (render, control_total,
    physics, recording, and the controller's stages: TIMING_KEYS and their breakdown).
    """

    KIND = "servo-sim run"
    SCHEMA_VERSION = 1
    ID = "run"
    OK = "converged"
    OPTIONAL = (
        "recording_note",
        "perturb_texture",
        "perturb_wrapped_fraction",
        "refine",
        "rolled_start_error_m",
        "rolled_start_error_deg",
        "lowest_error_mm",
        "lowest_error_deg",
    )
    READABLE = (
        "run",
        "stop_reason",
        "iterations",
        "initial_error_m",
        "initial_error_deg",
        "end_error_mm",
        "end_error_deg",
        "converged",
        "ape_cm",
        "ape_deg",
    )
    #: the measured quantities: each a finite number >= 0, or None where not measured
    MEASURES = (
        *_SERVO_MEASURES,
        "path_length_m",
        "ape_cm",
        "ape_deg",
        "length_ratio",
    )
    #: measured only by some runs (no note when absent): each a finite number >= 0 or None
    SOMETIMES = (
        "rolled_start_error_m",
        "rolled_start_error_deg",
        "lowest_error_mm",
        "lowest_error_deg",
    )
    #: the MEASURES every run has (a start, a length): never None
    ALWAYS_MEASURED = ("iterations", "initial_error_m", "initial_error_deg")

    run: int
    label: str
    method: str
    stop_reason: str
    iterations: int
    initial_error_m: float
    initial_error_deg: float
    end_error_mm: float
    end_error_deg: float
    converged: bool
    path_length_m: float
    ape_cm: float
    ape_deg: float
    length_ratio: float
    rotation: dict | None
    perturb_seed: int | None
    time_per_iteration_ms: dict
    rotation_compensation_ms: float
    recording_note: str | None = None
    perturb_texture: int | None = None
    perturb_wrapped_fraction: float | None = None
    refine: dict | None = None
    rolled_start_error_m: float | None = None
    rolled_start_error_deg: float | None = None
    lowest_error_mm: float | None = None
    lowest_error_deg: float | None = None

    @classmethod
    def check_values(cls, path: Path, lineno: int, obj: dict) -> None:
        """Each of MEASURES and SOMETIMES a finite number >= 0 or null (ALWAYS_MEASURED never
        null), a converged run with its end errors, stop_reason (and method, label) strings,
        perturb_wrapped_fraction a share in [0, 1] or null, time_per_iteration_ms an object of
        stage -> finite milliseconds >= 0 or null."""

        def bad(what: str) -> InputFileError:
            return InputFileError(path, f"line {lineno}: {what}")

        for k in cls.MEASURES + cls.SOMETIMES:
            v = obj.get(k)
            if v is None:
                if k in cls.ALWAYS_MEASURED:
                    raise bad(f"{k} is null (every run has one)")
                continue
            _check_measure(k, v, bad)
        if obj.get("converged") and (
            obj.get("end_error_mm") is None or obj.get("end_error_deg") is None
        ):
            raise bad("a converged run without its end error")
        for k in ("stop_reason", "method", "label"):
            if k in obj and not isinstance(obj[k], str):
                raise bad(f"{k} must be a string, got {obj[k]!r}")
        share = obj.get("perturb_wrapped_fraction")
        if share is not None and not (is_finite_number(share) and 0 <= share <= 1):
            raise bad(f"perturb_wrapped_fraction must be a share in [0, 1] or null, got {share!r}")
        for k in ("rotation", "refine"):
            if obj.get(k) is not None and not isinstance(obj[k], dict):
                raise bad(f"{k} must be an object or null, got {obj[k]!r}")
        _check_stage_times(obj, bad)


def _check_stage_times(obj: dict, bad) -> None:
    """time_per_iteration_ms, where present: an object of stage -> finite ms >= 0 or null."""
    t = obj.get("time_per_iteration_ms")
    if t is None:
        return
    if not isinstance(t, dict):
        raise bad(f"time_per_iteration_ms must be an object, got {t!r}")
    for stage, v in t.items():
        if v is not None and not _finite_nonnegative(v):
            raise bad(
                f"time_per_iteration_ms.{stage} must be a finite number >= 0 or null, got {v!r}"
            )


def _check_measure(k: str, v, bad) -> None:
    """A measure is a finite number >= 0; one in degrees (a rotation's angle) at most 180."""
    if not _finite_nonnegative(v):
        raise bad(f"{k} must be a finite number >= 0 or null, got {v!r}")
    if k.endswith("_deg") and v > 180 + 1e-6:
        raise bad(f"{k} must be at most 180 (an angle between two rotations), got {v!r}")


def _finite_nonnegative(v) -> bool:
    return is_finite_number(v) and v >= 0


@dataclass
class GraspTrialRecord(Record):
    """One grasp-sim trial (see vitvs_cli/sim/grasp/trial.py for the procedure).

    rotation: {angle_deg, ideal_deg, error_deg, scores, seconds, [executed_deg, reached]} or
    None (with --rotation-recheck, "rechecks" too). object_start (task grasp) or base_offset
    (task box): the trial's random draw.
    task: one of TASKS; task_of() reads it from older lines too.
    refine: as ServoRunRecord.refine (the servo steps of the trial).
    """

    KIND = "grasp-sim trial"
    SCHEMA_VERSION = 1
    ID = "trial"
    OK = "success"
    OPTIONAL = ("object_start", "base_offset", "recording_note", "refine")
    READABLE = ("trial", "category", "instance", "backbone", "success", "failure_reason")
    #: the tasks grasp-sim writes (scene kinds)
    TASKS = ("grasp", "box")
    #: older names of a task (and box categories of lines without a task) -> the task
    TASK_ALIASES = {"box_lifting": "box", "box-lifting": "box"}

    trial: int
    task: str
    category: str
    instance: str
    reference: str
    same_instance: bool
    repeat: int
    backbone: str
    mask: str
    success: bool
    failure_reason: str | None
    iterations: int
    servo_stop_reason: str
    initial_error_m: float
    initial_error_deg: float
    end_error_mm: float
    end_error_deg: float
    end_offset_mm: list
    rotation: dict | None
    object_start: dict | None
    base_offset: dict | None
    grasp: dict
    lift_height_m: float
    fingers_touching: dict
    table_contact: bool
    renderer: str
    sim_time_s: float
    wall_time_s: float
    time_per_iteration_ms: dict
    recording_note: str | None = None
    refine: dict | None = None

    #: the measured quantities a reader uses: each a finite number >= 0, or null / absent
    MEASURES = (*_SERVO_MEASURES, "sim_time_s", "wall_time_s")
    #: the same inside "grasp"
    GRASP_MEASURES = ("tcp_error_mm", "tilt_deg")
    #: what `report` groups trials by: strings (or null) where present
    NAMES = ("task", "category", "instance", "reference", "backbone", "mask", "method", "label")

    @classmethod
    def check_values(cls, path: Path, lineno: int, obj: dict) -> None:
        """Each of MEASURES (and GRASP_MEASURES in "grasp") a finite number >= 0 or null,
        "grasp" an object, the stage times as ServoRunRecord's; older lines may lack any."""

        def bad(what: str) -> InputFileError:
            return InputFileError(path, f"line {lineno}: {what}")

        grasp = obj.get("grasp")
        if grasp is not None and not isinstance(grasp, dict):
            raise bad(f"grasp must be an object, got {grasp!r}")
        values = [(k, obj.get(k)) for k in cls.MEASURES]
        values += [(f"grasp.{k}", (grasp or {}).get(k)) for k in cls.GRASP_MEASURES]
        for k, v in values:
            if v is not None:
                _check_measure(k, v, bad)
        for k in cls.NAMES:
            if obj.get(k) is not None and not isinstance(obj[k], str):
                raise bad(f"{k} must be a string, got {obj[k]!r}")
        _check_stage_times(obj, bad)

    @classmethod
    def task_of(cls, obj: dict) -> str:
        """The task of a trial line by the name grasp-sim writes ("grasp", "box").

        Older names ("box_lifting", "box-lifting") read as "box"; a line without a task is
        box lifting when its category is "box" (or an older name of it), else grasping.
        Any other task is returned as written.
        """
        task = obj.get("task")
        if not task:
            cat = str(obj.get("category")).lower()
            task = "box" if cat == "box" or cat in cls.TASK_ALIASES else "grasp"
        return cls.TASK_ALIASES.get(task, task)


def check_schema(cls: type[Record]) -> None:
    """ID, OK, OPTIONAL and READABLE name fields of the class (a TypeError at import if not)."""
    fields = set(cls.fields())
    named = {"ID": (cls.ID,), "OK": (cls.OK,), "OPTIONAL": cls.OPTIONAL, "READABLE": cls.READABLE}
    for what, names in named.items():
        unknown = [n for n in names if n not in fields]
        if unknown:
            raise TypeError(f"{cls.__name__}.{what} names no field: {', '.join(unknown)}")
    lacking = [n for n in (cls.ID, cls.OK) if n not in cls.READABLE]
    if lacking or set(cls.READABLE) & set(cls.OPTIONAL):
        raise TypeError(f"{cls.__name__}.READABLE must hold ID and OK and no OPTIONAL field")


RECORD_TYPES: tuple[type[Record], ...] = (ServoRunRecord, GraspTrialRecord)
for _cls in RECORD_TYPES:
    check_schema(_cls)
del _cls

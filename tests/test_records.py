"""vitvs_cli.records: the readable subset of each record class and the task names of trials."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pytest

from vitvs_cli.records import (
    RECORD_TYPES,
    GraspTrialRecord,
    Record,
    ServoRunRecord,
    check_schema,
)

GOLDEN = Path(__file__).parent / "data" / "golden"


@pytest.mark.parametrize("cls", RECORD_TYPES, ids=lambda c: c.__name__)
def test_the_readable_subset_is_a_subset_of_the_fields_in_line_order(cls):
    fields = cls.fields()
    readable = cls.readable()
    assert readable and set(readable) <= set(fields)
    assert set(readable) == set(cls.READABLE) and len(readable) == len(cls.READABLE)
    assert list(readable) == sorted(readable, key=fields.index)
    assert cls.ID in readable and cls.OK in readable
    assert not set(readable) & set(cls.OPTIONAL)
    assert set(readable) <= set(cls.required())


@pytest.mark.parametrize(
    "cls,golden",
    [(ServoRunRecord, "servo_orb.jsonl"), (GraspTrialRecord, "grasp_dense_sift.jsonl")],
    ids=["servo", "grasp"],
)
def test_a_line_the_simulators_wrote_has_every_readable_field(cls, golden):
    lines = [json.loads(x) for x in (GOLDEN / golden).read_text().splitlines()]
    assert lines
    for line in lines:
        assert set(cls.readable()) <= set(line)
        assert set(line) <= set(cls.fields())


def test_the_readable_subset_leaves_out_what_report_reads_with_a_default():
    # summarize: r.get("length_ratio"); row labels built from config.json; task from category
    assert "length_ratio" not in ServoRunRecord.readable()
    assert "label" not in ServoRunRecord.readable()
    assert "task" not in GraspTrialRecord.readable()


def _bad_class(**consts):
    @dataclass
    class Bad(Record):
        KIND = "bad"
        SCHEMA_VERSION = 1
        ID = "n"
        OK = "ok"
        READABLE = ("n", "ok")

        n: int
        ok: bool
        note: str | None = None

    for k, v in consts.items():
        setattr(Bad, k, v)
    return Bad


def test_check_schema_accepts_a_consistent_class():
    check_schema(_bad_class())


@pytest.mark.parametrize(
    "consts,match",
    [
        ({"READABLE": ("n", "ok", "nope")}, r"Bad\.READABLE names no field: nope"),
        ({"OPTIONAL": ("gone",)}, r"Bad\.OPTIONAL names no field: gone"),
        ({"ID": "id"}, r"Bad\.ID names no field: id"),
        ({"READABLE": ("n",)}, r"must hold ID and OK"),
        ({"READABLE": ("n", "ok", "note"), "OPTIONAL": ("note",)}, "no OPTIONAL field"),
    ],
)
def test_check_schema_refuses_a_readable_subset_that_is_not_one(consts, match):
    with pytest.raises(TypeError, match=match):
        check_schema(_bad_class(**consts))


@pytest.mark.parametrize(
    "line,task",
    [
        ({"task": "grasp", "category": "mug"}, "grasp"),
        ({"task": "box", "category": "box"}, "box"),  # as grasp-sim writes it
        ({"task": "box_lifting", "category": "box"}, "box"),  # older lines
        ({"task": "box-lifting", "category": "box"}, "box"),
        ({"category": "box"}, "box"),  # no task: the category decides
        ({"category": "Box_Lifting"}, "box"),
        ({"category": "box-lifting"}, "box"),
        ({"category": "mug"}, "grasp"),
        ({"task": None, "category": "shoe"}, "grasp"),
        ({"task": "grasp", "category": "box"}, "grasp"),  # a task given wins
        ({"task": "stack", "category": "box"}, "stack"),  # unknown tasks as written
    ],
)
def test_task_of_reads_the_task_by_the_name_grasp_sim_writes(line, task):
    assert GraspTrialRecord.task_of(line) == task


def test_the_tasks_are_the_ones_grasp_sim_writes():
    from vitvs_cli.sim.grasp.scene import TASKS

    assert GraspTrialRecord.TASKS == TASKS
    assert not set(GraspTrialRecord.TASK_ALIASES) & set(TASKS)
    assert set(GraspTrialRecord.TASK_ALIASES.values()) <= set(TASKS)

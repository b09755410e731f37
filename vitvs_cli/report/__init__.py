"""`vitvs report`: the paper's tables and figures from run logs. Reads files only; never simulates.

Modules: inputs (finding and reading logs, merging shards and copies, grouping rows), tables
(Table I, II, precision, outcomes, paired, frame rate, ours beside the paper's), paper (the
published numbers, quoted), plots (one function per PNG) and index (write_report: every table
and plot plus index.md).
This package never imports `vitvs_cli.sim`.
"""

from ..summary import table2
from .index import ReportResult, write_report
from .inputs import (
    POOLED_FIELDS,
    Inputs,
    RunDir,
    ServoGroup,
    find_logs,
    group_runs,
    read_run_dir,
    read_timings,
    read_trials,
    row_config,
    row_facts,
    unique_labels,
)
from .paper import PAPER_TABLE1, PAPER_TABLE2, PaperRow, paper_match
from .tables import (
    frame_rate_tables,
    grasp_precision_table,
    outcomes_table,
    paired_table,
    precision_table,
    table1,
    table1_vs_paper,
)

__all__ = [
    "PAPER_TABLE1",
    "PAPER_TABLE2",
    "POOLED_FIELDS",
    "Inputs",
    "PaperRow",
    "ReportResult",
    "RunDir",
    "ServoGroup",
    "find_logs",
    "frame_rate_tables",
    "grasp_precision_table",
    "outcomes_table",
    "paired_table",
    "precision_table",
    "group_runs",
    "paper_match",
    "read_run_dir",
    "read_timings",
    "read_trials",
    "row_config",
    "row_facts",
    "table1",
    "table1_vs_paper",
    "table2",
    "unique_labels",
    "write_report",
]

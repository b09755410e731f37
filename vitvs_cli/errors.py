"""Typed errors. Library code raises these; only the CLI turns them into a message and exit code.

Exit codes: 2 for usage errors (bad options or input files), 1 for runtime errors.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable
from pathlib import Path


def unknown_names(kind: str, unknown: Iterable[str], known: Iterable[str], prefix: str = "") -> str:
    """The message for names that are not among `known`: "unknown option(s) lk_windw (did you
    mean lk_window?)", or, when none is close, the known names (up to 30 of them). `prefix`
    ("control.") is put before every name shown, not compared."""
    unknown, known = sorted(unknown), sorted(known)
    msg = f"unknown {kind}(s) {', '.join(prefix + n for n in unknown)}"
    hints = [c[0] for n in unknown if (c := difflib.get_close_matches(n, known, n=1, cutoff=0.6))]
    if hints:
        return f"{msg} (did you mean {', '.join(prefix + h for h in dict.fromkeys(hints))}?)"
    if known and len(known) <= 30:
        return f"{msg}; known: {', '.join(prefix + n for n in known)}"
    return msg


class VitvsError(Exception):
    """Base of every error vitvs raises on purpose."""

    exit_code = 1


class VitvsUsageError(VitvsError):
    """The caller gave something invalid: an option value, a config key, a file."""

    exit_code = 2


class ConfigError(VitvsUsageError):
    """A configuration value or key is invalid."""


class InputFileError(VitvsUsageError):
    """An input file is missing, unreadable or malformed. The message names the file."""

    def __init__(self, path: str | Path, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")

    def __reduce__(self):  # survive pickling between worker processes
        return (type(self), (self.path, self.problem))


class OutputFileError(VitvsUsageError):
    """An output file cannot be written (no such folder, no access, a folder of that name).
    The message names the path the user gave, never the hidden temporary file beside it."""

    def __init__(self, path: str | Path, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: cannot write ({problem})")

    def __reduce__(self):
        return (type(self), (self.path, self.problem))


class RunDirBusyError(VitvsError):
    """Another vitvs job is writing into the same run directory (its lock is held)."""


class VitvsWarning(UserWarning):
    """Something the user should know that does not stop the command (the CLI prints it as
    one `vitvs: warning:` line): an option the chosen backbone ignores, an implausible unit."""


class ShapeError(VitvsUsageError):
    """An array has the wrong shape or dtype."""


class WeightsError(VitvsError):
    """Pretrained weights are missing or do not fit the architecture."""


class WeightsFileError(WeightsError, InputFileError):
    """A weights file the user named has wrong keys or shapes, or cannot be read."""

    exit_code = 2


class NotEnoughFeaturesError(VitvsError):
    """Fewer usable correspondences than the control law needs."""

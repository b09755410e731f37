"""One runner for batches of independent, seeded trials (servo-sim runs, grasp-sim trials).

An experiment supplies a world (built once per process: renderer, robot, controllers with
their desired views cached) and a trial function; the runner does the rest:

    result = run_batch(out, experiment, workers=4, shard="0/2", record="failed")

Run directory (`prefix` "runs" or "trials", `item` "run" or "trial"):
    config.json              resolved configuration: the experiment's sections, "controller"
                             (what really runs: backbone, weights file, ...), "records" (the
                             record schema), "threads"
    <prefix>.jsonl           one JSON line per finished item, appended and synced
                             (<prefix>-shard<i>of<n>.jsonl per shard; they merge when read)
    traj/<item>_<id>.npz     the item's arrays
    rrd/<item>_<id>.rrd      Rerun recordings (--record all|failed|none|N)
Running again into the same directory skips finished items; a directory of another
configuration (any section in `config_keys`, the controller, the record schema), or one whose
logs lost their config.json, is refused; --overwrite starts again. A job holds a lock on its
log file (`.<log>.lock`) while it runs: a second identical job into the same directory is
refused at once (shards have their own logs and run side by side). A job that fails or is
interrupted before its first item is logged leaves no config.json (nor a directory) behind.
Items are deterministic given the configuration and their id, so
shards and worker processes give the same records as one process.

Stop reasons of a servo loop (`StopRule`, in this order): "lost" (no usable step for
lost_window steps), "settled" (|twist| < settle_velocity for settle_window steps); a loop
that ends without one stops at "max_iterations". servo-sim uses sim/protocol.StopMonitor
instead (its "strict" rules are these plus "diverged"); grasp-sim uses StopRule.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import numpy as np

from .errors import ConfigError, InputFileError, OutputFileError, RunDirBusyError, VitvsWarning
from .io import PARSE_ERRORS


# Stop rules ---------------------------------------------------------------------------------
@dataclass
class StopRule:
    """Counts calm and lost steps; `update` says why the loop stops, or None to go on."""

    settle_velocity: float
    settle_window: int
    lost_window: int
    calm: int = 0
    lost: int = 0

    def update(self, ok: bool, twist: np.ndarray) -> str | None:
        """After one step: ok (the step had usable features) and the commanded twist (6,)."""
        self.lost = 0 if ok else self.lost + 1
        self.calm = self.calm + 1 if ok and np.linalg.norm(twist) < self.settle_velocity else 0
        if self.lost >= self.lost_window:
            return "lost"
        if self.calm >= self.settle_window:
            return "settled"
        return None


def item_seed(seed: int, item: int) -> int:
    """A per-item seed derived from the configuration seed and the item's id (or index)."""
    return int(np.random.SeedSequence([seed, item]).generate_state(1)[0])


# The experiment interface -------------------------------------------------------------------
@dataclass
class ItemResult:
    """What a trial function returns: its record (a records.* dataclass) and its arrays."""

    record: Any
    arrays: dict


class World(Protocol):
    """Per-process state of an experiment. `recordable` (optional, default True): whether its
    items have anything to record."""

    def describe(self) -> dict: ...

    def close(self) -> None: ...


class Experiment(Protocol):
    """What servo-sim and grasp-sim supply to `run_batch` (picklable: workers rebuild it).

    record_type: the records.Record class of its records (ID, OK, check_line). prefix: of the
    log and item files. config_keys: the config.json sections that must match to resume. extend: a
    section whose "n" may grow on resume (more items of the same recipe), or None.
    """

    record_type: type
    prefix: str
    label: str
    config_keys: tuple[str, ...]
    extend: str | None

    def items(self) -> list[tuple[int, Any]]:
        """(id, payload) of every item, in order."""

    def build_world(self) -> World: ...

    def resolved_config(self) -> dict:
        """config.json without "controller", "records" and "threads" (the runner adds them)."""

    def run(self, world: World, item_id: int, item: Any, recorder=None) -> ItemResult:
        """One item (deterministic given the configuration and item_id)."""

    def open_recorder(self, world: World, item_id: int, item: Any, path: Path):
        """A recorder for one item, writing `path` (closed by the runner: close(keep=...))."""


class BatchResult(NamedTuple):
    records: list[dict]  # every record of this shard, sorted by id
    skipped: int  # items already in the directory
    notes: list[str]  # warnings (e.g. a truncated log line)


# Run directory ------------------------------------------------------------------------------
def parse_shard(shard: str | None) -> tuple[int, int] | None:
    if shard is None:
        return None
    m = re.fullmatch(r"([0-9]+)/([0-9]+)", shard)  # ASCII digits: int() also takes "1_0", "٣"
    if m is None:
        raise ConfigError(f"--shard must look like i/n (e.g. 0/4), got {shard!r}")
    i, n = int(m[1]), int(m[2])
    if not (n >= 1 and 0 <= i < n):
        raise ConfigError(f"--shard {shard}: need 0 <= i < n")
    return i, n


def shard_ids(n_items: int, shard: tuple[int, int] | None) -> list[int]:
    """Deterministic subset: item indices i, i + n, i + 2n, ... of range(n_items)."""
    ids = list(range(n_items))
    return ids if shard is None else ids[shard[0] :: shard[1]]


def log_file(out: Path, shard: tuple[int, int] | None, prefix: str = "runs") -> Path:
    """`<prefix>.jsonl`, or `<prefix>-shard<i>of<n>.jsonl` for one shard of the work."""
    if shard is None:
        return out / f"{prefix}.jsonl"
    return out / f"{prefix}-shard{shard[0]}of{shard[1]}.jsonl"


def read_records(
    out: Path,
    notes: list[str] | None = None,
    prefix: str = "runs",
    record_type: type | None = None,
) -> list[dict]:
    """All records in a directory (every shard's `<prefix>*.jsonl`). A partial last line (a
    run killed mid-write) is skipped with a note naming the file; any other bad line is an
    error. With `record_type` (a records.* class), each line is checked as a reader checks
    it (Record.check_line: fields, id, outcome and the values' types)."""
    from .io import read_jsonl

    notes = [] if notes is None else notes
    out_records = []
    for f in sorted(Path(out).glob(f"{prefix}*.jsonl")):
        for i, r in read_jsonl(f, notes):
            if record_type is not None:
                record_type.check_line(f, i, r)
            out_records.append(r)
    return out_records


def _refuse_another_kind(cfg_file: Path, config: dict) -> None:
    """InputFileError when cfg_file is another command's (grasp-sim's directory given to
    servo-sim): never resumed, and never emptied by --overwrite. An unreadable file is left to
    the caller's checks."""
    try:
        old = json.loads(cfg_file.read_text())
    except (OSError, *PARSE_ERRORS):
        return
    kinds = [c.get("records") if isinstance(c, dict) else None for c in (old, config)]
    kinds = [k.get("kind") if isinstance(k, dict) else None for k in kinds]
    if kinds[0] and kinds[1] and kinds[0] != kinds[1]:
        raise InputFileError(
            cfg_file,
            f"this is a directory of {kinds[0]}s, not of {kinds[1]}s (another command's "
            "output); use another --out",
        )


def prepare_dir(
    out: Path,
    config: dict,
    overwrite: bool,
    keys: tuple[str, ...],
    prefix: str = "runs",
    extend: str | None = None,
    shard_log: Path | None = None,
    record_type: type | None = None,
) -> bool:
    """Create the run directory or check that it holds work of the same configuration.

    keys: the config.json sections that must match (e.g. "scene", "servo", "controller");
    prefix: of the log files (`<prefix>*.jsonl`) and of the per-item files in traj/ and rrd/;
    extend: a section whose "n" may grow (more items asked for: the same recipe, extended).
    --overwrite removes all of those first (their temporary files included); with a shard's
    log (shard_log) it is refused while other logs hold work (it would delete other shards').
    Logs without a config.json are refused (their configuration is unknown). A grown `extend`
    section is written only once the logs read back (with record_type's checks), so a resume
    refused for a bad log line leaves config.json as it was.
    Returns True if it wrote a new config.json (the directory held no work).
    """
    from .io import dumps, write_json

    cfg_file = out / "config.json"
    item = prefix.removesuffix("s")  # runs -> run_0001.npz, trials -> trial_0001.npz
    _refuse_another_kind(cfg_file, config)  # before --overwrite deletes anything
    if overwrite and out.exists() and shard_log is not None:
        others = [
            f.name
            for f in sorted(out.glob(f"{prefix}*.jsonl"))
            if f.name != shard_log.name and f.stat().st_size > 0
        ]
        if others:
            raise ConfigError(
                f"--overwrite with --shard would delete the work of the other shards in {out} "
                f"({', '.join(others[:3])}{', ...' if len(others) > 3 else ''}); overwrite "
                "without --shard first (one job), then start the shards"
            )
    if overwrite and out.exists():
        for f in (
            list(out.glob(f"{prefix}*.jsonl"))
            + list(out.glob(f"traj/{item}_*.npz"))
            + list(out.glob(f"rrd/{item}_*.rrd"))
            + list(out.glob(f"traj/.{item}_*"))
            + list(out.glob(f"rrd/.{item}_*"))
            + list(out.glob(".config.json.*"))
        ):
            f.unlink(missing_ok=True)
        cfg_file.unlink(missing_ok=True)
    if cfg_file.exists():
        try:
            old = with_added_options(json.loads(cfg_file.read_text()))
        except (*PARSE_ERRORS, UnicodeDecodeError):
            raise InputFileError(
                cfg_file, "not valid JSON; use --overwrite to start again"
            ) from None
        if not isinstance(old, dict):
            raise InputFileError(
                cfg_file,
                f"expected a JSON object, got {type(old).__name__}; use --overwrite to start again",
            )
        new = json.loads(dumps(config))
        for key in keys:
            was, asked = comparable(old.get(key), new[key]), comparable(new[key], old.get(key))
            if was != asked:
                raise InputFileError(
                    cfg_file,
                    f"this directory holds {prefix} of another {key} configuration "
                    f"({first_difference(was, asked, key)}); "
                    "use another --out or --overwrite",
                )
        ext_old = old.get(extend) if extend is not None else None
        n_old = ext_old.get("n", 0) if isinstance(ext_old, dict) else 0
        if isinstance(n_old, bool) or not isinstance(n_old, int) or n_old < 0:
            raise InputFileError(
                cfg_file, f"{extend}.n must be an integer >= 0, got {n_old!r} (edited?)"
            )
        if extend is not None and new[extend]["n"] > n_old:
            read_records(out, [], prefix, record_type)  # raises on a bad line, before the write
            write_json(cfg_file, {**old, extend: new[extend]})
        return False
    orphans = [
        f
        for f in sorted(out.glob(f"{prefix}*.jsonl")) + sorted(out.glob(f"traj/{item}_*.npz"))
        if f.stat().st_size > 0
    ]
    if orphans:
        raise InputFileError(
            cfg_file,
            f"missing, but {orphans[0]} holds {prefix} of an unknown configuration; "
            "use another --out or --overwrite",
        )
    out.mkdir(parents=True, exist_ok=True)
    write_json(cfg_file, config)
    return True


@contextlib.contextmanager
def locked(log: Path):
    """Hold an exclusive lock on `log` (a file `.<name>.lock` beside it) for the block; a
    RunDirBusyError at once if another job holds it. Released (and removed) afterwards; the
    operating system releases it too when the job dies."""
    import fcntl

    lock = log.parent / f".{log.name}.lock"
    try:
        f = open(lock, "a+")  # noqa: SIM115 - held for the block
    except OSError as e:  # a directory this user cannot write: name it, not the lock file
        raise OutputFileError(log.parent, e.strerror or type(e).__name__) from None
    try:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunDirBusyError(
                f"{log.parent}: another vitvs job is writing {log.name} (lock {lock.name}); "
                "wait for it, or give this one another --out or --shard"
            ) from None
        try:
            yield
        finally:
            lock.unlink(missing_ok=True)
    finally:
        f.close()


def _held(lock: Path) -> bool:
    """Another job holds this lock file (one left by a killed job is held by nobody)."""
    import fcntl

    try:
        with open(lock) as f:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
            return False
    except OSError:  # gone meanwhile
        return False


def remove_stale_temps(out: Path, names: list[str]) -> None:
    """Temporary files (io.temp_beside: `.<name>.*`) of the items this job is about to run,
    left by a job killed mid-write. Only this job's items: other shards may be writing."""
    for name in names:
        for sub, suffix in (("traj", ".npz"), ("rrd", ".rrd")):
            for f in (out / sub).glob(f".{name}{suffix}.*"):
                f.unlink(missing_ok=True)


def _undo_empty_start(out: Path, created_dir: bool, created_cfg: bool, log: Path) -> None:
    """Nothing was logged: remove the config.json this job wrote (and the directory it made),
    so that a corrected re-run is not refused as another configuration. Not while another
    job's log (a shard's) holds work or another job holds its lock: that work is of this
    config.json, which it was started against."""
    if log.exists() and log.stat().st_size > 0:
        return
    prefix = re.sub(r"(-shard[0-9]+of[0-9]+)?\.jsonl$", "", log.name)
    others = [f for f in out.glob(f"{prefix}*.jsonl") if f != log and f.stat().st_size > 0]
    others += [
        f for f in out.glob(f".{prefix}*.jsonl.lock") if f.name != f".{log.name}.lock" and _held(f)
    ]
    if others:
        return
    if created_cfg:
        (out / "config.json").unlink(missing_ok=True)
        if log.exists():
            log.unlink()
    if created_dir:
        for sub in ("traj", "rrd", ""):
            d = out / sub if sub else out
            with contextlib.suppress(OSError):
                d.rmdir()  # only if empty


#: a key that marks a config.json section as holding the controller's options
_CONTROLLER_MARK = "rotation_score"


def check_record_every(value) -> None:
    """--record-every of servo-sim and grasp-sim: an integer (numpy's too, not a bool) >= 1,
    else a ConfigError."""
    if isinstance(value, bool) or not (isinstance(value, int | np.integer) and value >= 1):
        raise ConfigError(f"--record-every must be an integer >= 1, got {value!r}")


def with_added_options(cfg):
    """A config.json object (or a section of one) with config.ADDED_OPTIONS filled into every
    nested section that holds controller options and lacks them; a copy, cfg is unchanged."""
    from .config import ADDED_OPTIONS

    if isinstance(cfg, list):
        return [with_added_options(v) for v in cfg]
    if not isinstance(cfg, dict):
        return cfg
    out = {k: with_added_options(v) for k, v in cfg.items()}
    if _CONTROLLER_MARK in out:
        for k, v in ADDED_OPTIONS.items():
            out.setdefault(k, v)
    return out


#: config keys that hold a file's location beside its content hash `<key>_sha256`
HASHED_SUFFIX = "_sha256"


def comparable(section, other=None):
    """A config.json section as two runs' configurations are compared: a file's location
    (`poster_image`) is left out where the SHA-256 of its content (`poster_image_sha256`) is
    recorded, so the same image in another folder is the same configuration.

    With `other` (the section it is compared with): the location is left out only where both
    hold the same hash (so a changed image, or an image against none, shows its path first);
    a hash that `other` lacks (a directory written before hashes were recorded) is left out
    instead, and the location compared as it was then.
    """
    if not isinstance(section, dict):
        return section
    out = dict(section)
    for key in [k for k in section if k.endswith(HASHED_SUFFIX)]:
        location = key.removesuffix(HASHED_SUFFIX)
        if other is None:
            if section[key] is not None:
                out.pop(location, None)
        elif not isinstance(other, dict) or key not in other:
            del out[key]
        elif section[key] is not None and other[key] == section[key]:
            out.pop(location, None)
    return out


def _differences(old, new, path: str) -> list[tuple[str, object, object]]:
    """Every setting (path, old, new) where two JSON values differ, in the old one's order."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in [*old, *(k for k in new if k not in old)]:
            if k not in old or k not in new or old[k] != new[k]:
                out += _differences(old.get(k), new.get(k), f"{path}.{k}")
        return out
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        out = []
        for i, (a, b) in enumerate(zip(old, new, strict=True)):
            if a != b:
                out += _differences(a, b, f"{path}[{i}]")
        return out
    return [(path, old, new)]


def first_difference(old, new, path: str) -> str:
    """The first setting where two JSON values differ, "path.to.key: OLD here, NEW asked",
    and the names of up to three more (one option, e.g. --protocol, moves several)."""

    def short(v) -> str:
        t = json.dumps(v)
        return t if len(t) <= 60 else t[:57] + "..."

    (where, a, b), *more = _differences(old, new, path) or [(path, old, new)]
    also = ""
    if more:
        names = ", ".join(m[0] for m in more[:3])
        also = f"; also {names}" + (f" and {len(more) - 3} more" if len(more) > 3 else "")
    return f"{where}: {short(a)} here, {short(b)} asked{also}"


def append_record(path: Path, record: dict) -> None:
    """One line per item, flushed and synced so a kill loses at most the item in progress."""
    from .io import dumps

    line = dumps(record) + "\n"  # strict JSON: a NaN is logged as null
    with open(path, "a") as f:
        f.write(line)
        f.flush()
        os.fsync(f.fileno())


def truncate_partial_line(path: Path) -> None:
    """An item killed mid-write leaves a line without its newline: drop it before appending.
    A last line that is whole JSON without its newline (an editor's save, a copy) is a
    finished item that read_records counted: it gets its newline instead."""
    if not path.exists():
        return
    data = path.read_bytes()
    if not data or data.endswith(b"\n"):
        return
    cut = data.rfind(b"\n") + 1
    try:
        whole = isinstance(json.loads(data[cut:]), dict)
    except PARSE_ERRORS:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        whole = False
    if whole:
        with open(path, "ab") as f:
            f.write(b"\n")
    else:
        path.write_bytes(data[:cut])


# Recording ----------------------------------------------------------------------------------
def check_record(record: str) -> str:
    if record in ("all", "failed", "none") or re.fullmatch(r"[0-9]+", record):
        return record
    raise ConfigError(f"--record must be all, failed, none or a number, got {record!r}")


def record_wanted(record: str, item_id: int) -> bool:
    """--record all|failed|none|N (N: the first N item ids)."""
    if record in ("all", "failed"):
        return True
    if record == "none":
        return False
    return item_id < int(record)


def record_or_replay(
    record: str, item_id: int, run: Callable[[], ItemResult], recorded_run, ok_key: str
) -> ItemResult:
    """Run one item and record it as --record asks.

    run(): the item without a recorder; recorded_run(): the same item with one, or None if
    the item has nothing to record. With --record failed the item runs unrecorded and, only
    if its record's `ok_key` is false, once more with the recorder: items are deterministic
    (seeded), so the replay is the same item.
    """
    wanted = recorded_run is not None and record_wanted(record, item_id)
    if wanted and record != "failed":
        return recorded_run()
    res = run()
    if wanted and not getattr(res.record, ok_key):
        again = recorded_run()
        if again.record.iterations != res.record.iterations:
            res.record.recording_note = "the recorded replay differs from the logged item"
    return res


def _recorded(experiment: Experiment, world: World, item_id: int, item, path: Path):
    try:
        rec = experiment.open_recorder(world, item_id, item, path)
    except BaseException:  # a kill while it opened: no temporary file left behind
        for f in path.parent.glob(f".{path.name}.*"):
            f.unlink(missing_ok=True)
        raise
    try:
        res = experiment.run(world, item_id, item, rec)
    except BaseException:
        rec.close(keep=False)
        raise
    finish = getattr(rec, "finish", None)  # the run summary (and a servo run's PBVS reference)
    if finish is not None:
        finish(res.record.to_dict(), res.arrays)
    rec.close(keep=True)
    return res


# Batch execution ----------------------------------------------------------------------------
_STATE: tuple[Experiment, World] | None = None


def set_threads(threads: int) -> None:
    """torch and OpenCV threads of this process."""
    import cv2
    import torch

    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)


def torch_threads() -> int:
    import torch

    return torch.get_num_threads()


def _init_worker(experiment: Experiment) -> None:
    global _STATE
    # Ctrl-C reaches the whole process group: the parent stops the pool and reports it once.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    set_threads(1)
    _STATE = (experiment, experiment.build_world())


def _task(args) -> dict:
    """One item in a worker: run, write its arrays and (maybe) its recording, return the
    record as a dict."""
    item_id, item, out, record = args
    experiment, world = _STATE
    name = f"{experiment.prefix.removesuffix('s')}_{item_id:04d}"
    recordable = getattr(world, "recordable", True)
    res = record_or_replay(
        record,
        item_id,
        lambda: experiment.run(world, item_id, item),
        (lambda: _recorded(experiment, world, item_id, item, out / "rrd" / f"{name}.rrd"))
        if recordable
        else None,
        experiment.record_type.OK,
    )
    from .io import write_npz

    write_npz(out / "traj" / f"{name}.npz", **res.arrays)
    return res.record.to_dict()


def run_batch(
    out: Path,
    experiment: Experiment,
    workers: int = 1,
    shard: str | None = None,
    record: str = "failed",
    overwrite: bool = False,
    progress: bool = True,
    threads: int | None = None,
) -> BatchResult:
    """Run (or resume) every item of `experiment` (this shard's) into the directory `out`.

    workers: processes (each builds its world once, one thread each); threads: torch/OpenCV
    threads of this process (None: leave them). The world is built here first, so bad weights
    or an unreadable scene fail before the directory exists or a worker starts (a Pool whose
    initializer raises restarts its workers forever); with one worker it runs the items.
    """
    out = Path(out)
    check_record(record)
    sh = parse_shard(shard)
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if threads is not None:
        if threads < 1:
            raise ConfigError(f"--threads must be >= 1, got {threads}")
        set_threads(threads)
    items = experiment.items()
    world = experiment.build_world()
    id_key = experiment.record_type.ID
    lfile = log_file(out, sh, experiment.prefix)
    created_dir = not out.exists()
    created_cfg = started = False
    stack = contextlib.ExitStack()
    try:
        config = experiment.resolved_config()
        config["controller"] = world.describe()
        config["records"] = experiment.record_type.schema()
        config["threads"] = {"torch": 1 if workers > 1 else torch_threads(), "workers": workers}
        keys = (*experiment.config_keys, "controller", "records")
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise InputFileError(out, f"cannot create the run directory ({e.strerror})") from None
        stack.enter_context(locked(lfile))
        created_cfg = prepare_dir(
            out,
            config,
            overwrite,
            keys,
            experiment.prefix,
            experiment.extend,
            shard_log=lfile if sh is not None else None,
            record_type=experiment.record_type,
        )
        notes: list[str] = []
        done: dict[int, dict] = {}
        for r in read_records(out, notes, experiment.prefix, experiment.record_type):
            if done.setdefault(r[id_key], r) is not r:  # as `report` reads them: the first
                notes.append(f"{out}: {id_key} {r[id_key]} logged twice; the first line kept")
        truncate_partial_line(lfile)
        mine = [items[i] for i in shard_ids(len(items), sh)]
        if record.isdigit() and items and min(i for i, _ in items) >= int(record):
            ids = sorted(i for i, _ in items)
            warnings.warn(  # now, not with the notes after a run of hours
                f"--record {record}: no {experiment.prefix.removesuffix('s')} id is below "
                f"{record} (ids {ids[0]}..{ids[-1]}): nothing is recorded",
                VitvsWarning,
                stacklevel=2,
            )
        todo = [(i, it) for i, it in mine if i not in done]
        records = [done[i] for i, _ in mine if i in done]
        item = experiment.prefix.removesuffix("s")
        remove_stale_temps(out, [f"{item}_{i:04d}" for i, _ in todo])
        started = True  # from here on _run_items closes the world
        result = _run_items(out, experiment, world, workers, record, progress, lfile, todo)
    except BaseException:
        if not started:
            world.close()
        stack.close()  # the lock file goes first: the directory may be removed
        _undo_empty_start(out, created_dir, created_cfg, lfile)
        raise
    finally:
        stack.close()
    records.extend(result)
    records.sort(key=lambda r: r[id_key])
    return BatchResult(records, len(mine) - len(todo), notes)


def _run_items(out, experiment, world, workers, record, progress, lfile, todo) -> list[dict]:
    """Run `todo` ((id, item) pairs), appending each record to `lfile` as it finishes; the
    new records. Closes `world` (workers build their own)."""
    global _STATE
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    ok_key = experiment.record_type.OK
    records: list[dict] = []
    tasks = [(i, it, out, record) for i, it in todo]
    columns = [
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn(f"{ok_key} {{task.fields[rate]}}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    ]
    serial = workers == 1 or len(tasks) <= 1
    if not (tasks and serial):
        world.close()  # workers build their own
    with Progress(*columns, disable=not progress, transient=False) as bar:
        task = bar.add_task(experiment.label, total=len(tasks), rate="-")

        def finished(rec: dict) -> None:
            append_record(lfile, rec)
            records.append(rec)
            k = sum(bool(r[ok_key]) for r in records)
            bar.update(task, advance=1, rate=f"{k}/{len(records)}")

        if tasks and serial:
            _STATE = (experiment, world)
            try:
                for t in tasks:
                    finished(_task(t))
            finally:
                world.close()
                _STATE = None
        elif tasks:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            n = min(workers, len(tasks))
            with ctx.Pool(n, initializer=_init_worker, initargs=(experiment,)) as pool:
                for rec in pool.imap_unordered(_task, tasks):
                    finished(rec)
    return records

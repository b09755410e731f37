"""Inputs of `vitvs report`: finding logs, reading run directories, merging shards and copies.

Reads files only. A servo-sim run directory is config.json + runs.jsonl / runs-shard<i>of<n>.jsonl
(+ traj/*.npz); grasp-sim trials are trials*.jsonl; frame-rate logs are frame_rate*.jsonl.

The keys a run or trial line must have are the readable subset of its record class
(vitvs_cli.records: ServoRunRecord.readable(), GraspTrialRecord.readable()); a line lacking
one is an InputFileError naming the file and line. Older or hand-made lines may lack the rest.

Rows: one per configuration (config.json's "scene" and "servo" minus POOLED_FIELDS); runs of one
configuration from several directories and all shards are merged, a (seed, run) pair counted once.
"""

from __future__ import annotations

import json
import math
import os
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from ..config import is_finite_number
from ..errors import InputFileError, VitvsUsageError
from ..io import PARSE_ERRORS, parse_error_text, read_jsonl
from ..records import GraspTrialRecord, ServoRunRecord
from ..runs import HASHED_SUFFIX, comparable, with_added_options

#: servo fields that do not define a row: runs differing only in these are pooled.
POOLED_FIELDS = ("seed",)

TIMING_FIELDS = ("method", "backbone", "input_size", "beta", "control_loop_ms", "machine")

_METHOD_ORDER = {"pbvs": 0, "dvs": 1, "sift": 2, "orb": 3, "akaze": 4, "vitvs": 5}


# Reading ------------------------------------------------------------------------------------
def _require(path: Path, lineno: int, obj: dict, names: tuple[str, ...], what: str) -> None:
    missing = [n for n in names if n not in obj]
    if missing:
        raise InputFileError(path, f"line {lineno}: not a {what} (missing {', '.join(missing)})")


@dataclass
class RunDir:
    """One servo-sim run directory: its resolved configuration and every finished run."""

    path: Path
    config: dict
    records: list[dict]  # each with "_dir" (str) added: where its traj/ lives


def read_run_dir(path: Path, notes: list[str]) -> RunDir:
    """config.json and every runs*.jsonl (all shards) of a servo-sim run directory."""
    path = Path(path)
    cfg_file = path / "config.json"
    config = _read_config(cfg_file)
    if config is not None and not isinstance(config, dict):
        raise InputFileError(cfg_file, f"expected a JSON object, got {type(config).__name__}")
    if config is None or not isinstance(config.get("servo"), dict):
        raise InputFileError(cfg_file, 'not a servo-sim configuration (no "servo" section)')
    _check_config(cfg_file, config)
    method = config["servo"].get("method")
    planned = _poses_n(cfg_file, config)
    records = []
    labels: dict[str, int] = {}
    for f in sorted(path.glob("runs*.jsonl")):
        for i, rec in read_jsonl(f, notes):
            ServoRunRecord.check_line(f, i, rec)  # the id sorts, the flag counts
            if method is not None and rec.get("method", method) != method:
                raise InputFileError(
                    f,
                    f"line {i}: a {rec['method']!r} run in a directory of {method!r} runs "
                    "(config.json); one directory holds one configuration",
                )
            if planned is not None and rec["run"] >= planned:
                raise InputFileError(
                    f,
                    f"line {i}: run {rec['run']} of a directory started for {planned} poses "
                    "(config.json poses.n; runs are 0 to n - 1): edited?",
                )
            if isinstance(rec.get("label"), str):
                labels[rec["label"]] = labels.get(rec["label"], 0) + 1
            records.append({**rec, "_dir": str(path)})
    if len(labels) > 1:
        notes.append(
            f"{path}: its runs carry {len(labels)} labels "
            f"({'; '.join(f'{k!r} x{v}' for k, v in labels.items())}; written by several "
            "versions?); the row is named by the first"
        )
    _note_missing_measures(path, records, notes)
    return RunDir(path, config, records)


#: servo settings that `report` reads itself (labels, sorting, the alpha sweep): their types
_SERVO_TYPES = {
    "method": (str,),
    "backbone": (str, type(None)),
    "perturb": (str, type(None)),
    "protocol": (str,),
    "texture_filter": (str,),
    "rotation_compensation": (bool,),
    "alpha": (int, float),
}


#: scene settings that `report` reads (plots, labels, grouping) and their kinds
_SCENE_NUMBERS = ("poster_width_m", "poster_height_m", "poster_z_m")
_SCENE_STRINGS = ("kind", "poster_image", "texture_filter")


def _check_scene(cfg_file: Path, config: dict) -> None:
    """config.json's scene section (servo-sim's or grasp-sim's): an object whose settings that
    `report` reads have their kinds; InputFileError naming the file and the key otherwise."""
    scene = config.get("scene")
    if scene is not None and not isinstance(scene, dict):
        raise InputFileError(cfg_file, f'"scene" must be an object, got {type(scene).__name__}')
    for key, v in (scene or {}).items():
        if key in _SCENE_NUMBERS and v is not None and not is_finite_number(v):
            raise InputFileError(cfg_file, f"scene.{key} must be a finite number, got {v!r}")
        if key in _SCENE_STRINGS and v is not None and not isinstance(v, str):
            raise InputFileError(cfg_file, f"scene.{key} must be a string, got {v!r}")


def _poses_n(cfg_file: Path, config: dict) -> int | None:
    """config.json "poses.n", the poses the directory was started for (grown on resume);
    None where it does not say (older directories). InputFileError if it is no count."""
    poses = config.get("poses")
    if poses is None or (isinstance(poses, dict) and "n" not in poses):
        return None
    n = poses.get("n") if isinstance(poses, dict) else None
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        got = n if isinstance(poses, dict) else poses
        raise InputFileError(cfg_file, f"poses.n must be an integer >= 0, got {got!r} (edited?)")
    return n


def _check_config(cfg_file: Path, config: dict) -> None:
    """The sections and settings of config.json that `report` reads have the types the
    simulator writes; InputFileError naming the file and the key otherwise."""
    _check_scene(cfg_file, config)
    servo = config["servo"]
    for key, types in _SERVO_TYPES.items():
        if key not in servo:
            continue
        v = servo[key]
        bad = not isinstance(v, types) or (bool not in types and isinstance(v, bool))
        if not bad and key == "alpha":
            bad = not math.isfinite(v)
        if bad:
            raise InputFileError(cfg_file, f"servo.{key} has the wrong type: {v!r}")


def _note_missing_measures(path: Path, records: list[dict], notes: list[str]) -> None:
    """A note for every measure that some converged runs lack: its mean and std are over
    the others, so the table's n (all converged runs) is not that column's n."""
    conv = [r for r in records if r.get("converged")]
    for k in ServoRunRecord.MEASURES:
        n = sum(r.get(k) is None for r in conv)
        if n:
            notes.append(
                f"{path}: {n} of {len(conv)} converged runs have no {k}; its figures are over "
                f"the other {len(conv) - n}"
            )


def _read_config(cfg_file: Path) -> dict | list | None:
    if not cfg_file.is_file():
        return None
    try:
        cfg = json.loads(cfg_file.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise InputFileError(cfg_file, f"cannot read ({e})") from None
    except PARSE_ERRORS as e:
        raise InputFileError(cfg_file, f"not valid JSON ({parse_error_text(e)})") from None
    return with_added_options(cfg)  # options added since it was written, as they ran then


@dataclass
class Inputs:
    """What was found under the paths given to `report`."""

    run_dirs: list[Path] = field(default_factory=list)
    trial_files: list[Path] = field(default_factory=list)
    timing_files: list[Path] = field(default_factory=list)


def _file_kind(name: str) -> str | None:
    if not name.endswith(".jsonl"):
        return None
    if name.startswith("trials"):
        return "trials"
    if name.startswith("frame_rate"):
        return "timing"
    return None


def holds_logs(folder: Path) -> bool:
    """A run directory's files directly in `folder`: config.json, runs*.jsonl or the logs
    `report` reads (the place for a report is beside run directories, not inside one)."""
    for f in folder.iterdir():
        name = f.name
        log = name == "config.json" or (name.startswith("runs") and name.endswith(".jsonl"))
        if (log or _file_kind(name) is not None) and f.is_file():
            return True
    return False


def find_logs(paths: list[Path], exclude: Path | None = None) -> Inputs:
    """Every log under `paths` (directories searched recursively; `exclude` skipped).

    Raises InputFileError for a missing path, a path with no logs in it, and runs*.jsonl
    without the config.json that says which configuration they belong to.
    """
    if not paths:
        raise VitvsUsageError("report: give at least one run directory")
    found = Inputs()
    seen: set[Path] = set()
    hits = 0
    skip = exclude.resolve() if exclude is not None else None

    def add(kind: str, p: Path) -> None:
        nonlocal hits
        hits += 1
        r = p.resolve()
        if r not in seen:
            seen.add(r)
            {"servo": found.run_dirs, "trials": found.trial_files, "timing": found.timing_files}[
                kind
            ].append(p)

    for p in map(Path, paths):
        if not p.exists():
            raise InputFileError(p, "not found")
        hits = 0
        if p.is_file():
            kind = _file_kind(p.name)
            if kind is None:
                raise InputFileError(
                    p, "expected a run directory, a trials*.jsonl or a frame_rate*.jsonl file"
                )
            add(kind, p)
            continue
        for root, dirs, files in os.walk(p):
            rootp = Path(root)
            dirs.sort()
            dirs[:] = [
                d
                for d in dirs
                if d not in ("traj", "rrd")
                and not d.startswith(".")
                and (skip is None or (rootp / d).resolve() != skip)
            ]
            names = set(files)
            runs = sorted(n for n in names if n.startswith("runs") and n.endswith(".jsonl"))
            cfg = _read_config(rootp / "config.json") if "config.json" in names else None
            if isinstance(cfg, dict) and isinstance(cfg.get("servo"), dict):
                add("servo", rootp)  # and on into its folders: a run directory inside it
                continue
            if runs:
                problem = (
                    "missing"
                    if cfg is None
                    else f"expected a JSON object, got {type(cfg).__name__}"
                    if not isinstance(cfg, dict)
                    else "not a servo-sim configuration"
                )
                raise InputFileError(
                    rootp / "config.json",
                    f"{problem}: {runs[0]} cannot be grouped without its configuration",
                )
            for n in sorted(names):
                kind = _file_kind(n)
                if kind is not None:
                    add(kind, rootp / n)
        if hits == 0:
            raise InputFileError(
                p,
                "no run logs in it or below it (expected config.json with runs*.jsonl, "
                "trials*.jsonl or frame_rate*.jsonl)",
            )
    return found


# Grouping -----------------------------------------------------------------------------------
@dataclass
class ServoGroup:
    """All runs of one configuration (one row of Table I)."""

    key: str  # canonical JSON of the configuration that defines the row
    config: dict  # {"scene": ..., "servo": ... minus POOLED_FIELDS}
    label: str
    records: list[dict]
    dirs: list[Path]
    seeds: list
    versions: list

    @property
    def servo(self) -> dict:
        return self.config["servo"]


def row_config(config: dict) -> dict:
    """The part of a run directory's config.json that defines a row."""
    servo = {k: v for k, v in config["servo"].items() if k not in POOLED_FIELDS}
    return {"scene": config.get("scene"), "servo": servo}


def _flat(cfg: dict) -> dict:
    out = dict(cfg["servo"])
    for k, v in (cfg.get("scene") or {}).items():
        out[f"scene.{k}"] = v
    return out


def _fmt_value(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, dict):
        return json.dumps(v, sort_keys=True)
    return str(v)


def _label_value(key: str, v) -> str:
    if key == "scene.poster_image" and v is None:
        return "built-in"  # a scene without an image: the procedural poster
    if key.endswith("_sha256") and isinstance(v, str):
        return v[:12]  # enough to tell two files apart in a label
    return _fmt_value(v)


def _label_key(d: dict, k: str) -> str:
    # a key a directory lacks (one written before it existed) is not the same as a null:
    # the two are grouped apart, so their labels must tell them apart too
    return json.dumps(d[k], sort_keys=True, default=str) if k in d else "\0unset"


def unique_labels(items: list[tuple[str, dict]], exclude: tuple[str, ...] = ()) -> list[str]:
    """Labels made unique: base labels shared by several items get their differing values."""
    by_base: dict[str, list[int]] = defaultdict(list)
    for i, (base, _) in enumerate(items):
        by_base[base].append(i)
    out = [base for base, _ in items]
    for base, idx in by_base.items():
        if len(idx) < 2:
            continue
        keys = sorted({k for i in idx for k in items[i][1]} - set(exclude))
        diff = [k for k in keys if len({_label_key(items[i][1], k) for i in idx}) > 1]
        # a file's content hash only where its path does not already tell the rows apart
        diff = [
            k
            for k in diff
            if not (k.endswith(HASHED_SUFFIX) and k.removesuffix(HASHED_SUFFIX) in diff)
        ]
        for i in idx:
            if diff:
                out[i] = (
                    base
                    + " ("
                    + ", ".join(
                        f"{k}={_label_value(k, items[i][1].get(k))}"
                        if k in items[i][1]
                        else f"{k} unset"
                        for k in diff
                    )
                    + ")"
                )
    return out


def _base_label(servo: dict, records: list[dict]) -> str:
    if records and isinstance(records[0].get("label"), str):
        return records[0]["label"]
    s = str(servo.get("method"))
    if s == "vitvs":
        s += f" [{servo.get('backbone')}]" + (
            "" if servo.get("rotation_compensation") else " no-rot-comp"
        )
    p = servo.get("perturb")
    return s + (f" perturbed ({p})" if p else " unperturbed")


def _sort_key(cfg: dict):
    s = cfg["servo"]
    return (
        _METHOD_ORDER.get(s.get("method"), 99),
        str(s.get("backbone")) if s.get("method") == "vitvs" else "",
        not s.get("rotation_compensation", True),
        str(s.get("perturb") or ""),
        json.dumps(cfg, sort_keys=True),
    )


def group_runs(run_dirs: list[RunDir], notes: list[str]) -> list[ServoGroup]:
    """Runs merged per configuration, sorted (PBVS, DVS, SIFT, ORB, AKAZE, ViT-VS, ...)."""
    groups: dict[str, ServoGroup] = {}
    seen: dict[str, set] = defaultdict(set)
    for rd in run_dirs:
        cfg = row_config(rd.config)
        # one row per poster content: the same file in two folders is one configuration
        key = json.dumps({**cfg, "scene": comparable(cfg["scene"])}, sort_keys=True, default=str)
        g = groups.get(key)
        if g is None:
            g = groups[key] = ServoGroup(key, cfg, "", [], [], [], [])
        g.dirs.append(rd.path)
        seed = rd.config["servo"].get("seed")
        if seed not in g.seeds:
            g.seeds.append(seed)
        version = rd.config.get("vitvs_version")
        if version not in g.versions:
            g.versions.append(version)
        dup = 0
        for rec in rd.records:
            ident = (json.dumps(seed), rec["run"])
            if ident in seen[key]:
                dup += 1
                continue
            seen[key].add(ident)
            g.records.append({**rec, "_seed": seed})
        if dup:
            notes.append(
                f"{rd.path}: {dup} run(s) already read for the same configuration and seed "
                "(the same run number twice in this directory, or in another shard or "
                "directory); counted once, as first read"
            )
    out = []
    for g in sorted(groups.values(), key=lambda g: _sort_key(g.config)):
        if not g.records:
            notes.append(f"{', '.join(map(str, g.dirs))}: no finished runs; row skipped")
            continue
        g.records.sort(key=lambda r: (json.dumps(r.get("_seed")), r["run"]))
        planned = _planned_poses(run_dirs, g)
        if planned is not None and len(g.records) < planned:
            notes.append(
                f"{', '.join(map(str, g.dirs))}: {len(g.records)} of the {planned} poses "
                "finished (a partial row: its figures are over these runs only)"
            )
        if len(g.versions) > 1:
            notes.append(
                f"{', '.join(map(str, g.dirs))}: runs of one configuration written by vitvs "
                f"{', '.join(map(str, g.versions))}; merged"
            )
        out.append(g)
    # the poster is an axis of its own: where the rows have more than one, every row names
    # its poster (by file name; a label tells same-named files apart by their content hash)
    posters = [_poster_name(g.config.get("scene")) for g in out]
    several = len(set(posters)) > 1
    bases = [
        _base_label(g.servo, g.records) + (f" (poster {p})" if several else "")
        for g, p in zip(out, posters, strict=True)
    ]
    exclude = ("scene.poster_image",) if several else ()
    labels = unique_labels([(b, _flat(g.config)) for b, g in zip(bases, out, strict=True)], exclude)
    # the last resort: rows whose settings differ only where a label does not show it (a
    # file's location against its hash) are named by their directories
    counts = defaultdict(int)
    for label in labels:
        counts[label] += 1
    for g, label in zip(out, labels, strict=True):
        g.label = label if counts[label] == 1 else f"{label} [{', '.join(map(str, g.dirs))}]"
    return out


def _planned_poses(run_dirs: list[RunDir], g: ServoGroup) -> int | None:
    """The runs a row was started for: per seed it pools, the most poses any of its
    directories of that seed was started for (config.json "poses.n"; shards of one run share
    it), summed over the seeds; None where no directory says (older ones)."""
    per_seed: dict[str, int] = {}
    for rd in run_dirs:
        n = _poses_n(rd.path / "config.json", rd.config)  # read_run_dir checked it
        if rd.path in g.dirs and n:
            seed = json.dumps(rd.config["servo"].get("seed"))
            per_seed[seed] = max(per_seed.get(seed, 0), n)
    return sum(per_seed.values()) if per_seed else None


def _poster_name(scene) -> str:
    """A scene's poster as a label names it: the image's file name, or built-in."""
    image = scene.get("poster_image") if isinstance(scene, dict) else None
    return "built-in" if image is None else Path(str(image)).name


#: the sections of a grasp-sim config.json that a resumed run compares (grasp/run.py), less
#: the seed: trials of one configuration under several seeds are pooled, as servo-sim runs are
GRASP_CONFIG_SECTIONS = ("scene", "grasp_sim", "objects")


def _trials_config(trials_file: Path) -> tuple[dict | None, object]:
    """(configuration, seed) of a trials*.jsonl: the grasp-sim config.json beside it (its
    compared sections less the seed, and the seed), or (None, None) where there is none (a
    hand-made or copied file)."""
    cfg_file = trials_file.parent / "config.json"
    cfg = _read_config(cfg_file)
    if not isinstance(cfg, dict) or not isinstance(cfg.get("grasp_sim"), dict):
        return None, None
    _check_scene(cfg_file, cfg)
    out = {k: comparable(cfg.get(k)) for k in GRASP_CONFIG_SECTIONS}
    out["grasp_sim"] = {k: v for k, v in out["grasp_sim"].items() if k not in POOLED_FIELDS}
    return out, cfg["grasp_sim"].get("seed")


def _dotted(d: dict, prefix: str = "") -> dict:
    """Nested dicts as one level of dotted keys ("scene.control.max_iterations"); an empty
    dict has no keys."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_dotted(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _grasp_labels(items: list[tuple[str, dict]]) -> list[str]:
    """Table II's column heads for configurations (backbone, dotted config): the backbone and
    its refine mode unless `none`; configurations of one task (the scene's kind) that share
    that get, each, the settings among them that differ (by their last name,
    `max_iterations=800`; a setting a configuration does not have is not named). Equal heads
    are one column: a grasp and a box configuration of one method share it, as the paper's
    Table II has them."""
    bases = []
    for backbone, flat in items:
        mode = flat.get("grasp_sim.refine")
        bases.append(backbone + (f", refine {mode}" if mode not in (None, "none") else ""))
    out = list(bases)
    by_task: dict[tuple, list[int]] = defaultdict(list)
    for i, (base, (_, flat)) in enumerate(zip(bases, items, strict=True)):
        by_task[base, flat.get("scene.kind")].append(i)
    for idx in by_task.values():
        if len(idx) < 2:
            continue
        keys = sorted({k for i in idx for k in items[i][1]})
        diff = [k for k in keys if len({_label_key(items[i][1], k) for i in idx}) > 1]
        last = [k.rsplit(".", 1)[-1] for k in diff]
        names = [n if last.count(n) == 1 else k for k, n in zip(diff, last, strict=True)]
        for i in idx:
            shown = [
                f"{n}={_label_value(k, items[i][1][k])}"
                for k, n in zip(diff, names, strict=True)
                if items[i][1].get(k) is not None
            ]
            if shown:
                out[i] = f"{bases[i]} ({', '.join(shown)})"
    return out


def read_trials(files: list[Path], notes: list[str]) -> list[dict]:
    """Every grasp-sim trial, a (configuration, seed, backbone, task, category, instance,
    trial) counted once.

    A file's configuration is the grasp-sim config.json beside it (`_trials_config`); trials
    of two configurations of one task are never merged, whatever their ids: each trial gets
    `_column` (`_grasp_labels`: `dense-sift, refine local (max_iterations=800)`), Table II has
    a column for each, and a grasp and a box configuration of one method share one. A file
    without a config.json is its backbone's column (marked "no config.json" beside a
    configured one).
    """
    out, seen, dup = [], set(), 0
    columns: dict[tuple, tuple[str, dict]] = {}
    for f in files:
        cfg, seed = _trials_config(f)
        key = None if cfg is None else json.dumps(cfg, sort_keys=True, default=str)
        for i, rec in read_jsonl(f, notes):
            GraspTrialRecord.check_line(f, i, rec)  # the id sorts, the flag counts
            task = GraspTrialRecord.task_of(rec)  # an older "box_lifting" is "box"
            backbone = str(rec["backbone"])
            ident = (key, json.dumps(seed), backbone, task, str(rec["category"]))
            ident += (str(rec["instance"]), json.dumps(rec["trial"]))
            if ident in seen:
                dup += 1
                continue
            seen.add(ident)
            col = (key, backbone)
            columns.setdefault(col, (backbone, {} if cfg is None else _dotted(cfg)))
            out.append({**rec, "task": task, "_file": str(f), "_col": col, "_seed": ident[1]})
    if dup:
        notes.append(
            f"{dup} duplicate grasp-sim trial(s) (same configuration, seed, backbone, object "
            "and trial) skipped"
        )
    configured = [c for c in columns if c[0] is not None]
    labels = dict(zip(configured, _grasp_labels([columns[c] for c in configured]), strict=True))
    for key, backbone in columns:  # a file without config.json: its backbone, unless taken
        if key is None:
            taken = backbone in {labels[c] for c in configured}
            labels[key, backbone] = backbone + (" (no config.json)" if taken else "")
    for rec in out:
        key, _ = rec["_col"]
        rec["_column"] = labels[rec.pop("_col")]
        rec["_config"] = key  # None for a file without config.json
    return out


#: a frame-rate record's fields that its table and plot sort and group by (null allowed:
#: input_size and beta of a sparse baseline)
_TIMING_KINDS = {"method": (str,), "backbone": (str,), "input_size": (int,), "beta": (int,)}
_TIMING_KINDS["refine"] = (str,)  # frame_rate.py's --refine (absent before it: "none")


def read_timings(files: list[Path], notes: list[str]) -> list[dict]:
    """Frame-rate records; a configuration timed again on the same machine: the last counts."""
    latest: dict[str, dict] = {}
    for f in files:
        for i, rec in read_jsonl(f, notes):
            _require(f, i, rec, TIMING_FIELDS, "frame-rate record")
            loop = rec["control_loop_ms"]
            med = loop.get("median") if isinstance(loop, dict) else None
            if isinstance(med, bool) or not isinstance(med, int | float):
                raise InputFileError(f, f"line {i}: control_loop_ms must hold a numeric median")
            if not (math.isfinite(med) and med > 0):
                raise InputFileError(
                    f, f"line {i}: control_loop_ms.median must be a finite number > 0, got {med!r}"
                )
            for k, kinds in _TIMING_KINDS.items():
                v = rec.get(k)
                if v is not None and (not isinstance(v, kinds) or isinstance(v, bool)):
                    raise InputFileError(f, f"line {i}: {k} has the wrong type: {v!r}")
            if rec.get("backbone") is None:
                raise InputFileError(f, f"line {i}: backbone is null")
            key = json.dumps(
                [_machine(rec)]
                + [rec.get(k) for k in ("method", "backbone", "input_size", "beta")]
                + [rec.get("weights"), rec.get("device"), rec.get("refine") or "none"]
            )
            latest[key] = {**rec, "_file": str(f)}
    return list(latest.values())


def _machine(rec: dict) -> str:
    m = rec.get("machine")
    if isinstance(m, dict):
        return str(m.get("description") or json.dumps(m, sort_keys=True))
    return str(m)


def alpha_families(groups: list[ServoGroup]) -> list[tuple[str, list]]:
    """Configurations that differ only in alpha, when they hold 2+ alpha values."""
    fam: dict[str, list[ServoGroup]] = defaultdict(list)
    for g in groups:
        cfg = {"scene": comparable(g.config["scene"]), "servo": dict(g.servo)}
        cfg["servo"].pop("alpha", None)
        fam[json.dumps(cfg, sort_keys=True, default=str)].append(g)
    alphas = [{g.servo.get("alpha") for g in gs} for gs in fam.values()]
    # a configuration without alpha (a hand-edited config.json) is in no family
    fams = [gs for gs, a in zip(fam.values(), alphas, strict=True) if len(a - {None}) >= 2]
    fams = [[g for g in gs if g.servo.get("alpha") is not None] for gs in fams]
    labels = unique_labels(
        [(_base_label(gs[0].servo, gs[0].records), _flat(gs[0].config)) for gs in fams],
        exclude=("alpha",),
    )
    return [
        (lab, sorted(gs, key=lambda g: g.servo["alpha"]))
        for lab, gs in zip(labels, fams, strict=True)
    ]


# What a row was run with, for labels beside the paper -----------------------------------------
#: facts shown in a comparison row's label: name -> config keys looked up in servo, then scene.
FACT_KEYS = {
    "protocol": ("protocol",),
    "poster": ("poster", "poster_image"),
    "texture_filter": ("texture_filter",),
    "backbone": ("backbone",),
}


def row_facts(g: ServoGroup) -> dict[str, str]:
    """{"protocol", "poster", "texture_filter", "backbone", "n"} of a row as display strings.

    Read from config.json's servo section, then its scene section; a field the logs lack (older
    records) is "-". poster: a scene with "poster_image": null is the built-in poster.
    """
    out = {}
    sections = (g.config.get("servo") or {}, g.config.get("scene") or {})
    for name, keys in FACT_KEYS.items():
        value = "-"
        for sec in sections:
            hit = next((k for k in keys if k in sec), None)
            if hit is not None:
                v = sec[hit]
                if name == "poster" and v is None:
                    value = "built-in"
                elif v is not None:
                    value = Path(v).name if name == "poster" and isinstance(v, str) else _fmt(v)
                break
        out[name] = value
    if g.servo.get("method") != "vitvs" and out["backbone"] != "-":
        out["backbone"] = "-"  # classical methods and PBVS/DVS use no backbone
    out["n"] = str(len(g.records))
    return out


def _fmt(v) -> str:
    return json.dumps(v, sort_keys=True) if isinstance(v, dict | list) else _fmt_value(v)

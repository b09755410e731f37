"""Issue 13: a table of bad inputs over all five commands.

A fixture directory of broken files (made here: cut images, wrong arrays, bad scenes, corrupted
run directories of a real two-iteration pbvs run) is fed to match, rotate, servo-sim,
grasp-sim and report. Every case must exit with its code, print exactly one `vitvs: error:`
line on stderr (no traceback, no library's own line) and leave no new or changed file.
Every case fails before any heavy work (no servoing, no grasping).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from vitvs_cli.cli import main
from vitvs_cli.io import write_image
from vitvs_cli.sim.scene import DEFAULT_SCENE_FILE

SIFT = ["--backbone", "dense-sift"]
PBVS = ["servo-sim", "--method", "pbvs", "--protocol", "strict", "--poses", "1"]
PBVS += ["--max-iterations", "2"]
PBVS += ["--record", "none", "--no-progress"]
GRASP_SCENE = Path(__file__).resolve().parents[1] / "assets" / "scenes" / "grasp.toml"


class _Obj:
    pass


def _replace_key(text: str, key: str, value: str) -> str:
    """The TOML `text` with the first `key = ...` line set to `value`."""
    lines = text.splitlines()
    for i, ln in enumerate(lines):
        if ln.strip().startswith(f"{key} ") or ln.strip().startswith(f"{key}="):
            lines[i] = f"{key} = {value}"
            break
    else:
        raise AssertionError(key)
    return "\n".join(lines) + "\n"


def _records(d: Path) -> list[dict]:
    return [json.loads(s) for s in (d / "runs.jsonl").read_text().splitlines()]


def _write_records(d: Path, recs: list[dict]) -> None:
    (d / "runs.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))


@pytest.fixture(scope="module")
def broken(tmp_path_factory, pair):
    """A directory of broken inputs (and a few good ones to pair them with)."""
    b = tmp_path_factory.mktemp("broken")
    d = cv2.resize(pair[0], (320, 240), interpolation=cv2.INTER_AREA)
    write_image(b / "d.png", d)
    ok, jpg = cv2.imencode(".jpg", d)
    ok, png = cv2.imencode(".png", d)
    (b / "cut.jpg").write_bytes(jpg.tobytes()[: len(jpg) // 2])
    (b / "cut.png").write_bytes(png.tobytes()[: len(png) // 2])
    (b / "notimg.png").write_text("not an image\n")
    (b / "empty.png").write_bytes(b"")
    (b / "dir.png").mkdir()
    (b / "file").write_text("")  # outputs "under" it cannot be created
    write_image(b / "black.png", np.zeros_like(d))
    np.save(b / "depth3d.npy", np.ones((240, 320, 2), np.float32))
    np.save(b / "depth_ok.npy", np.full((240, 320), 0.6, np.float32))
    np.save(b / "depth_nan.npy", np.full((240, 320), np.nan, np.float32))
    np.save(b / "depth_neg.npy", np.full((240, 320), -1.0, np.float32))
    np.save(b / "depth_inf.npy", np.full((240, 320), np.inf, np.float32))
    np.save(b / "depth_complex.npy", np.full((240, 320), 0.6 + 0.1j, np.complex64))
    np.save(b / "depth_huge.npy", np.full((240, 320), 1e40, np.float64))  # inf as float32
    neginf = np.full((240, 320), 0.6, np.float32)
    neginf[:, :5] = -np.inf
    np.save(b / "depth_neginf.npy", neginf)
    write_image(b / "one.png", d[:1, :1])
    write_image(b / "thin.png", d[:, :3])  # 3 px wide: less than one patch
    # a PNG whose header claims 100000 x 100000 px: OpenCV refuses to decode it
    ihdr = struct.pack(">IIBBBBB", 100000, 100000, 8, 0, 0, 0, 0)  # grey, 8 bit
    png = [(b"IHDR", ihdr), (b"IDAT", zlib.compress(bytes(1000))), (b"IEND", b"")]
    (b / "huge.png").write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + b"".join(
            struct.pack(">I", len(x)) + t + x + struct.pack(">I", zlib.crc32(t + x)) for t, x in png
        )
    )
    (b / "isdir.json").mkdir()
    with open(b / "archive.npy", "wb") as f:  # an .npz archive named .npy
        np.savez(f, depth=np.ones((240, 320)))
    k = {"fx": 250.0, "fy": 250.0, "cx": 160.0, "cy": 120.0, "width": 320, "height": 240}
    (b / "K.json").write_text(json.dumps(k))
    (b / "K_list.json").write_text("[]\n")
    (b / "K_nan.json").write_text(json.dumps({**k, "fx": float("nan")}))
    (b / "K_str.json").write_text(json.dumps({**k, "fx": "250"}))
    (b / "K_focal.json").write_text(json.dumps({**k, "fx": 1e-160, "fy": 1e-160}))
    torch.save({"a": _Obj()}, b / "obj.pth")
    scene = Path(DEFAULT_SCENE_FILE).read_text()
    (b / "scene_inf.toml").write_text(_replace_key(scene, "width_m", "inf"))
    (b / "scene_nan.toml").write_text(_replace_key(scene, "height_m", "nan"))
    (b / "scene_bad.toml").write_text("[[[ not toml\n")
    (b / "scene_unknown.toml").write_text(scene + "\n[extra]\nx = 1\n")
    (b / "scene_tiny.toml").write_text(_replace_key(scene, "width", "1"))
    grasp = GRASP_SCENE.read_text()
    (b / "grasp_inf.toml").write_text(_replace_key(grasp, "fx", "inf"))
    (b / "grasp_gain.toml").write_text(_replace_key(grasp, "gain", "-1"))
    (b / "grasp_pairs.toml").write_text(_replace_key(grasp, "num_pairs", "0"))
    (b / "grasp_rev.toml").write_text(_replace_key(grasp, "x_m", "[0.54, 0.46]"))
    (b / "grasp_dup.toml").write_text(
        _replace_key(grasp, "instances", '["mug", "mug_black", "mug"]')
    )
    no_table = grasp.replace("[refine]\n", "").replace('local_method = "lk"\n', "")
    no_table = no_table.replace("fine_ransac_px = 0.0\n", "")
    (b / "grasp_refine.toml").write_text("refine = 1\n" + no_table)
    (b / "grasp_cam.toml").write_text(_replace_key(grasp, "width", "40000"))
    (b / "grasp_rgba.toml").write_text(_replace_key(grasp, "rgba", "[0.6, 0.6, 0.6, 2.0]"))
    (b / "grasp_many.toml").write_text(_replace_key(grasp, "trials", "5000"))
    box = (GRASP_SCENE.parent / "box.toml").read_text()
    (b / "box_offset.toml").write_text(_replace_key(box, "xy_m", "-0.02"))
    (b / "scene_noimage.toml").write_text(scene.replace("[poster]\n", '[poster]\nimage = ""\n'))
    # run directories: one real run of pbvs, then corrupted copies
    base = b / "runs_ok"
    with pytest.raises(SystemExit) as e:
        main([*PBVS, "-o", str(base)])
    assert e.value.code == 0
    rec = _records(base)[0]
    for name in ("garbage", "noconfig", "configlist", "runstr", "norun", "noconv", "negratio"):
        shutil.copytree(base, b / name)
    for name, value in (("nanend", float("nan")), ("infape", float("inf"))):
        shutil.copytree(base, b / name)
        key = "end_error_mm" if name == "nanend" else "ape_cm"
        (b / name / "runs.jsonl").write_text(json.dumps({**rec, key: value}) + "\n")
    _write_records(b / "negratio", [{**rec, "length_ratio": -5.0}])
    with open(b / "garbage" / "runs.jsonl", "a") as f:
        f.write("garbage\n")
    (b / "noconfig" / "config.json").unlink()
    (b / "configlist" / "config.json").write_text("[]\n")
    _write_records(b / "runstr", [{**rec, "run": "2"}])
    _write_records(b / "norun", [{k: v for k, v in rec.items() if k != "run"}])
    _write_records(b / "noconv", [{k: v for k, v in rec.items() if k != "converged"}])
    (b / "emptydir").mkdir()
    shutil.copytree(base, b / "graspdir")  # as if grasp-sim had written it
    cfg = json.loads((base / "config.json").read_text())
    cfg["records"] = {"kind": "grasp-sim trial", "version": 1}
    (b / "graspdir" / "config.json").write_text(json.dumps(cfg))
    os.mkfifo(b / "fifo.png")  # would block a reader forever
    corner = np.zeros((240, 320), np.uint8)
    corner[:3, :3] = 255  # a foreground smaller than one patch
    write_image(b / "corner_mask.png", corner)
    trial = {"trial": 0, "category": "mug", "instance": "mug", "backbone": "dense-sift"}
    trial.update(success=True, failure_reason=None)
    for name, extra in (
        ("trial_success_str", {"success": "false"}),
        ("trial_negative", {"end_error_mm": -3.0}),
        ("trial_nan_tcp", {"grasp": {"tcp_error_mm": float("nan")}}),
    ):
        (b / name).mkdir()
        (b / name / "trials.jsonl").write_text(json.dumps({**trial, **extra}) + "\n")
    timing = {"method": "vitvs", "backbone": "dense-sift", "input_size": 308, "beta": 1}
    timing["machine"] = "test"
    (b / "timing_nan").mkdir()
    (b / "timing_nan" / "frame_rate.jsonl").write_text(
        json.dumps({**timing, "control_loop_ms": {"median": float("nan")}}) + "\n"
    )
    (b / "timing_str").mkdir()
    (b / "timing_str" / "frame_rate.jsonl").write_text(
        json.dumps({**timing, "input_size": "448", "control_loop_ms": {"median": 9.0}}) + "\n"
    )
    # numbers and nesting a parser refuses with other errors than its decode error
    digits = "9" * 5000  # over Python's 4300-digit limit of int("...")
    (b / "K_bigint.json").write_text(json.dumps(k).replace('"width": 320', f'"width": {digits}'))
    (b / "scene_bigint.toml").write_text(_replace_key(scene, "width", digits))
    for name in ("bigint", "deep", "bigdeg", "rotstr", "scenestr"):
        shutil.copytree(base, b / name)
    line = (base / "runs.jsonl").read_text()
    assert f'"iterations": {rec["iterations"]},' in line
    line = line.replace(f'"iterations": {rec["iterations"]},', f'"iterations": {digits},')
    (b / "bigint" / "runs.jsonl").write_text(line)
    (b / "deep" / "config.json").write_text("[" * 100_000 + "]" * 100_000)
    _write_records(b / "bigdeg", [{**rec, "initial_error_deg": 1e300}])
    _write_records(b / "rotstr", [{**rec, "rotation": "x"}])
    cfg_s = json.loads((base / "config.json").read_text())
    cfg_s["scene"]["poster_width_m"] = "wide"
    (b / "scenestr" / "config.json").write_text(json.dumps(cfg_s))
    (b / "trial_task_list").mkdir()
    (b / "trial_task_list" / "trials.jsonl").write_text(
        json.dumps({**trial, "task": ["grasp"]}) + "\n"
    )
    (b / "grasp_kind_list").mkdir()
    (b / "grasp_kind_list" / "trials.jsonl").write_text(json.dumps(trial) + "\n")
    (b / "grasp_kind_list" / "config.json").write_text(
        json.dumps({"grasp_sim": {"seed": 0}, "scene": {"kind": ["grasp"]}, "objects": {}})
    )
    return b


def _depth_case(name: str, depth: str, intrinsics: str, needle: str) -> tuple:
    """A match case with --depth {b}/depth and --intrinsics {b}/intrinsics."""
    argv = ["match", *SIFT, "{b}/d.png", "{b}/d.png", "--depth", f"{{b}}/{depth}"]
    return (name, [*argv, "--intrinsics", f"{{b}}/{intrinsics}", "-o", "{w}/m.npz"], 2, needle)


def _report_case(name: str, folder: str, needle: str) -> tuple:
    """A report case: `report {b}/folder -o {w}/rep`, refused with exit code 2."""
    return (name, ["report", f"{{b}}/{folder}", "-o", "{w}/rep"], 2, needle)


# (id, argv with {b} = the broken directory and {w} = an empty work directory, exit code,
#  text the error line must contain)
CASES = [
    # match
    ("match-missing", ["match", *SIFT, "{b}/d.png", "{b}/nothere.png"], 2, "nothere.png"),
    ("match-not-image", ["match", *SIFT, "{b}/d.png", "{b}/notimg.png"], 2, "notimg.png"),
    ("match-empty-file", ["match", *SIFT, "{b}/empty.png", "{b}/d.png"], 2, "empty.png"),
    ("match-directory", ["match", *SIFT, "{b}/dir.png", "{b}/d.png"], 2, "is a directory"),
    ("match-cut-jpeg", ["match", *SIFT, "{b}/d.png", "{b}/cut.jpg"], 2, "truncated JPEG"),
    ("match-cut-png", ["match", *SIFT, "{b}/cut.png", "{b}/d.png"], 2, "cut.png"),
    ("match-one-image", ["match", *SIFT, "{b}/d.png"], 2, "give both"),
    ("match-seed", ["match", *SIFT, "--seed", "-1"], 2, "seed"),
    ("match-gain-inf", ["match", *SIFT, "--gain", "inf"], 2, "gain"),
    ("match-pairs-0", ["match", *SIFT, "--pairs", "0"], 2, "--pairs must be a positive"),
    ("match-size", ["match", *SIFT, "--size", "100"], 2, "100"),
    ("match-backbone", ["match", "--backbone", "nope"], 2, "nope"),
    ("match-cutoff", ["match", *SIFT, "--cutoff", "2"], 2, "cutoff"),
    (
        "match-depth-3d",
        ["match", *SIFT, "{b}/d.png", "{b}/d.png", "--depth", "{b}/depth3d.npy"]
        + ["--intrinsics", "{b}/K.json"],
        2,
        "depth3d.npy",
    ),
    (
        "match-depth-npz",
        ["match", *SIFT, "{b}/d.png", "{b}/d.png", "--depth", "{b}/archive.npy"]
        + ["--intrinsics", "{b}/K.json"],
        2,
        "archive.npy",
    ),
    ("match-depth-alone", ["match", *SIFT, "--depth", "{b}/depth3d.npy"], 2, "go together"),
    (
        "match-K-list",
        ["match", *SIFT, "{b}/d.png", "{b}/d.png", "--depth", "{b}/depth3d.npy"]
        + ["--intrinsics", "{b}/K_list.json"],
        2,
        "K_list.json",
    ),
    (
        "match-K-nan",
        ["match", *SIFT, "{b}/d.png", "{b}/d.png", "--depth", "{b}/depth3d.npy"]
        + ["--intrinsics", "{b}/K_nan.json"],
        2,
        "K_nan.json",
    ),
    ("match-out-suffix", ["match", *SIFT, "-o", "{w}/m.txt"], 2, "m.txt"),
    ("match-one-px", ["match", *SIFT, "{b}/one.png", "{b}/d.png"], 2, "one.png: 1x1 px"),
    ("match-thin", ["match", *SIFT, "{b}/d.png", "{b}/thin.png"], 2, "3x240 px is too small"),
    ("match-huge", ["match", *SIFT, "{b}/d.png", "{b}/huge.png"], 2, "huge.png: cannot read"),
    ("rotate-huge", ["rotate", *SIFT, "{b}/huge.png", "{b}/d.png"], 2, "too large to decode"),
    _depth_case("match-K-focal", "depth_ok.npy", "K_focal.json", "fx and fy must be in"),
    (
        "match-out-new-folders",  # the folders made for the .npz go again with it
        ["match", *SIFT, "-o", "{w}/new/sub/m.npz", "--json", "{b}/isdir.json"],
        2,
        "isdir.json",
    ),
    _depth_case("match-depth-nan", "depth_nan.npy", "K.json", "depth_nan.npy: no valid depth"),
    _depth_case("match-depth-inf", "depth_inf.npy", "K.json", "depth_inf.npy: no valid depth"),
    _depth_case("match-depth-negative", "depth_neg.npy", "K.json", "depth_neg.npy: negative"),
    _depth_case(
        "match-depth-neginf", "depth_neginf.npy", "K.json", "depth_neginf.npy: negative depth"
    ),
    _depth_case(
        "match-depth-complex", "depth_complex.npy", "K.json", "expected a 2-D float depth array"
    ),
    _depth_case("match-depth-huge", "depth_huge.npy", "K.json", "depth_huge.npy: depth of 1e+40"),
    _depth_case("match-K-string", "depth_ok.npy", "K_str.json", "fx must be a number, got '250'"),
    (
        "match-refine-shift-huge",
        ["match", *SIFT, "--refine-option", "max_shift=1e300", "-o", "{w}/m.npz"],
        2,
        "max_shift must be a number > 0 and <= 10",
    ),
    ("match-out-under-file", ["match", *SIFT, "-o", "{b}/file/m.npz"], 2, "file is a file, not"),
    (
        "match-json-under-file",  # the .npz is written first, then removed again
        ["match", *SIFT, "-o", "{w}/m.npz", "--json", "{b}/file/m.json"],
        2,
        "file/m.json",
    ),
    ("match-weights-object", ["match", "--weights", "{b}/obj.pth"], 2, "obj.pth"),
    ("match-weights-random", ["match", "--weights", "random"], 2, "random"),
    (
        "match-mask-empty",
        ["match", *SIFT, "{b}/d.png", "{b}/d.png", "--desired-mask", "{b}/black.png"],
        2,
        "mask is empty",
    ),
    ("match-bad-option", ["match", "--bogus"], 2, "--bogus"),
    # rotate
    ("rotate-angles-big", ["rotate", *SIFT, "--angles", "100000"], 2, "at most 360"),
    ("rotate-angles-0", ["rotate", *SIFT, "--angles", "0"], 2, "angles"),
    # one angle has no rival: nothing to choose, no margin to print
    ("rotate-angles-1", ["rotate", *SIFT, "--angles", "1"], 2, "at least 2 (one angle"),
    # a library message that opens with prose names the flag it is about
    *[
        (name, [cmd, *SIFT, *flag, "-o", out], 2, needle)
        for name, cmd, flag, out, needle in (
            ("rotate-angles-flag", "rotate", ["--angles", "1"], "{w}/r.json", "--angles: number"),
            (
                "rotate-margin-flag",
                "rotate",
                ["--rotation-margin", "2"],
                "{w}/r.json",
                "--rotation-margin: rotation margin",
            ),
            (
                "match-stride-flag",
                "match",
                ["--stride", "5"],
                "{w}/m.npz",
                "--stride: unsupported patch stride 5",
            ),
            (
                "match-beta-flag",
                "match",
                ["--beta", "9"],
                "{w}/m.npz",
                "--beta: binning hierarchy beta",
            ),
            (
                "servo-recheck-window-flag",
                "servo-sim",
                ["--rotation-recheck-window", "0", "--poses", "1"],
                "{w}/s",
                "--rotation-recheck-window: rotation re-check: window",
            ),
        )
    ],
    ("grasp-trials-0", ["grasp-sim", *SIFT, "--trials", "0", "-o", "{w}/g"], 2, "--trials 0"),
    ("rotate-seed", ["rotate", *SIFT, "--seed", "-1"], 2, "seed"),
    ("rotate-cut-jpeg", ["rotate", *SIFT, "{b}/cut.jpg", "{b}/d.png"], 2, "truncated JPEG"),
    ("rotate-out-suffix", ["rotate", *SIFT, "-o", "{w}/r.txt"], 2, "r.txt"),
    (
        "rotate-rrd-under-file",  # r.json is written first, then removed again
        ["rotate", *SIFT, "-o", "{w}/r.json", "--rrd", "{b}/file/r.rrd"],
        2,
        "file/r.rrd",
    ),
    # servo-sim
    ("servo-seed", [*PBVS, "--seed", "-1"], 2, "seed"),
    ("servo-gain-inf", [*PBVS, "--gain", "inf"], 2, "gain"),
    ("servo-pairs-0", [*PBVS, "--pairs", "0"], 2, "--pairs must be a positive integer, got 0"),
    ("servo-iterations-0", [*PBVS, "--max-iterations", "0"], 2, "--max-iterations must"),
    (
        "servo-refine-pairs",  # a refine option of the same name is not the flag's
        ["servo-sim", *SIFT, "--pairs", "8", "--refine-option", "num_pairs=-1", "-o", "{w}/s"],
        2,
        "error: refine: num_pairs must be an integer >= 0",
    ),
    (
        "servo-iterations-authors",  # the rule set that refuses it, then the flag
        ["servo-sim", "--method", "pbvs", "--max-iterations", "40", "-o", "{w}/s"],
        2,
        "error: protocol authors: --max-iterations must be >= 300",
    ),
    ("servo-dt-nan", [*PBVS, "--dt", "nan"], 2, "dt"),
    ("servo-method", ["servo-sim", "--method", "nope"], 2, "nope"),
    ("servo-scene-inf", [*PBVS, "--scene", "{b}/scene_inf.toml"], 2, "width_m"),
    ("servo-scene-nan", [*PBVS, "--scene", "{b}/scene_nan.toml"], 2, "height_m"),
    ("servo-scene-bad", [*PBVS, "--scene", "{b}/scene_bad.toml"], 2, "not valid TOML"),
    ("servo-scene-unknown", [*PBVS, "--scene", "{b}/scene_unknown.toml"], 2, "extra"),
    ("servo-scene-missing", [*PBVS, "--scene", "{b}/nothere.toml"], 2, "nothere.toml"),
    (
        "servo-scene-tiny",
        [*PBVS, "--scene", "{b}/scene_tiny.toml"],
        2,
        "scene_tiny.toml: camera: width and height must be in 16..4096 px",
    ),
    ("servo-poster-cut", [*PBVS, "--poster", "{b}/cut.jpg"], 2, "truncated JPEG"),
    ("servo-shard", [*PBVS, "--shard", "3/2"], 2, "shard"),
    ("servo-pbvs-perturb", [*PBVS, "--perturb", "authors"], 2, "--method pbvs reads no image"),
    ("servo-pbvs-filter", [*PBVS, "--texture-filter", "mipmap"], 2, "--texture-filter: --method"),
    ("servo-scene-noimage", [*PBVS, "--scene", "{b}/scene_noimage.toml"], 2, "poster.image: empty"),
    ("servo-record", [*PBVS, "--record", "some"], 2, "record"),
    ("servo-workers", [*PBVS, "--workers", "0"], 2, "workers"),
    ("servo-garbage-line", [*PBVS, "-o", "{b}/garbage"], 2, "line 2 is not valid JSON"),
    ("servo-no-config", [*PBVS, "-o", "{b}/noconfig"], 2, "config.json: missing"),
    ("servo-config-list", [*PBVS, "-o", "{b}/configlist"], 2, "expected a JSON object"),
    ("servo-run-string", [*PBVS, "-o", "{b}/runstr"], 2, "'run' must be an integer"),
    ("servo-no-run", [*PBVS, "-o", "{b}/norun"], 2, "record (missing run)"),
    ("servo-no-converged", [*PBVS, "-o", "{b}/noconv"], 2, "record (missing converged)"),
    ("servo-other-config", [*PBVS, "--gain", "0.5", "-o", "{b}/runs_ok"], 2, "another"),
    (
        "servo-into-grasp-dir-overwrite",  # --overwrite must not empty another command's folder
        [*PBVS, "--overwrite", "-o", "{b}/graspdir"],
        2,
        "a directory of grasp-sim trials, not of servo-sim runs",
    ),
    (
        "servo-into-grasp-dir",
        [*PBVS, "-o", "{b}/graspdir"],
        2,
        "a directory of grasp-sim trials, not of servo-sim runs",
    ),
    ("servo-out-under-file", [*PBVS, "-o", "{b}/file/s"], 2, "file/s"),
    (
        "servo-refine-option",
        ["servo-sim", *SIFT, "--refine", "local", "--refine-option", "bogus=1", "-o", "{w}/s"],
        2,
        "unknown option(s) bogus",
    ),
    (
        "servo-refine-option-typo",
        ["servo-sim", *SIFT, "--refine", "local", "--refine-option", "lk_windw=9", "-o", "{w}/s"],
        2,
        "unknown option(s) lk_windw (did you mean lk_window?)",
    ),
    # grasp-sim
    ("grasp-task", ["grasp-sim", "--task", "nope"], 2, "nope"),
    ("grasp-resolution", ["grasp-sim", "--resolution", "10x10"], 2, "resolution"),
    ("grasp-scene-inf", ["grasp-sim", "--scene", "{b}/grasp_inf.toml"], 2, "fx"),
    ("grasp-scene-bad", ["grasp-sim", "--scene", "{b}/scene_bad.toml"], 2, "scene_bad.toml"),
    ("grasp-seed", ["grasp-sim", *SIFT, "--seed", "-1", "-o", "{w}/g"], 2, "seed"),
    ("grasp-gain-inf", ["grasp-sim", *SIFT, "--gain", "inf", "-o", "{w}/g"], 2, "--gain (lambda)"),
    ("grasp-pairs-0", ["grasp-sim", *SIFT, "--pairs", "0", "-o", "{w}/g"], 2, "--pairs: must be"),
    ("grasp-pairs-short", ["grasp-sim", *SIFT, "-k", "0", "-o", "{w}/g"], 2, "--pairs: must be"),
    ("grasp-gain-neg", ["grasp-sim", *SIFT, "--gain", "-1", "-o", "{w}/g"], 2, "--gain: must be"),
    (
        "grasp-scene-gain",  # a scene file's value keeps the file's name for it
        ["grasp-sim", *SIFT, "--scene", "{b}/grasp_gain.toml", "-o", "{w}/g"],
        2,
        "grasp_gain.toml: control.gain: must be > 0",
    ),
    (
        "grasp-scene-pairs",  # checked when the file is read, named by its key
        ["grasp-sim", *SIFT, "--scene", "{b}/grasp_pairs.toml", "-o", "{w}/g"],
        2,
        "grasp_pairs.toml: features.num_pairs: must be a positive integer, got 0",
    ),
    ("grasp-shard", ["grasp-sim", *SIFT, "--shard", "x", "-o", "{w}/g"], 2, "shard"),
    *[
        (f"grasp-scene-{name}", ["grasp-sim", *SIFT, "--scene", f"{{b}}/{f}", "-o", "{w}/g"], 2, m)
        for name, f, m in (
            ("reversed", "grasp_rev.toml", "placement.x_m: [low, high] with low <= high"),
            ("duplicate", "grasp_dup.toml", "categories.mug.instances: 'mug' is listed twice"),
            ("refine", "grasp_refine.toml", "refine: expected a table [refine] of options"),
            ("camera", "grasp_cam.toml", "camera.width: must be in 16..4096 px, got 40000"),
            ("rgba", "grasp_rgba.toml", "table.rgba: values must be in 0..1"),
            ("trials", "grasp_many.toml", "trials: at most 1000 per instance, got 5000"),
            ("offset", "box_offset.toml", "base_offset.xy_m: a range, must be >= 0"),
        )
    ],
    ("grasp-trials-many", ["grasp-sim", *SIFT, "--trials", "1001", "-o", "{w}/g"], 2, "--trials"),
    ("grasp-no-names", ["grasp-sim", *SIFT, "--instances", ",", "-o", "{w}/g"], 2, "no names"),
    (
        "grasp-task-scene",  # --task grasp with a box scene: not silently box lifting
        ["grasp-sim", *SIFT, "--task", "grasp", "--scene", str(GRASP_SCENE.parent / "box.toml")]
        + ["-o", "{w}/g"],
        2,
        "box.toml is a box scene",
    ),
    ("grasp-mask", ["grasp-sim", *SIFT, "--mask", "nope", "-o", "{w}/g"], 2, "mask"),
    ("grasp-renderer", ["grasp-sim", *SIFT, "--renderer", "nope", "-o", "{w}/g"], 2, "renderer"),
    (
        "grasp-refine-option",
        ["grasp-sim", *SIFT, "--refine", "local", "--refine-option", "min_pairs=1", "-o", "{w}/g"],
        2,
        "min_pairs",
    ),
    # report
    _report_case("report-missing", "nothere", "nothere"),
    _report_case("report-empty-dir", "emptydir", "emptydir"),
    _report_case("report-garbage-line", "garbage", "line 2"),
    _report_case("report-run-string", "runstr", "'run' must be"),
    _report_case("report-no-run", "norun", "missing run"),
    _report_case("report-no-converged", "noconv", "converged"),
    _report_case("report-bigint", "bigint", "bigint/runs.jsonl: line 1"),
    _report_case("report-deep", "deep", "(nested too deeply)"),
    _report_case("report-angle-1e300", "bigdeg", "at most 180"),
    _report_case("report-rotation-str", "rotstr", "rotation must be"),
    _report_case("report-scene-str", "scenestr", "scene.poster_width_m"),
    _report_case("report-task-list", "trial_task_list", "task must be"),
    _report_case("report-kind-list", "grasp_kind_list", "scene.kind"),
    _report_case("report-timing-str", "timing_str", "input_size has"),
    ("report-out-under-file", ["report", "{b}/runs_ok", "-o", "{b}/file/rep"], 2, "file/rep:"),
    (
        "report-config-list",
        ["report", "{b}/configlist", "-o", "{w}/rep"],
        2,
        "config.json: expected a JSON object, got list",
    ),
    _report_case("report-negative-ratio", "negratio", "length_ratio"),
    _report_case("report-nan-end-error", "nanend", "end_error_mm"),
    _report_case("report-inf-ape", "infape", "ape_cm"),
    _report_case("report-no-config", "noconfig", "config.json"),
    ("report-out-file", ["report", "{b}/runs_ok", "-o", "{b}/d.png"], 2, "d.png"),
    ("report-trajectories", ["report", "{b}/runs_ok", "--trajectories", "-1"], 2, "-1"),
    # grasp-sim trial and frame-rate lines are checked as run lines are
    *[
        (f"report-{d}", ["report", f"{{b}}/{d}", "-o", "{w}/r"], 2, needle)
        for d, needle in (
            ("trial_success_str", "'success' must be true or false"),
            ("trial_negative", "end_error_mm must be a finite number >= 0"),
            ("trial_nan_tcp", "grasp.tcp_error_mm must be a finite number >= 0"),
            ("timing_nan", "control_loop_ms.median must be a finite number > 0"),
        )
    ],
    # an empty value (`-o "$OUT"` with OUT unset) would mean the current directory
    ("report-out-empty", ["report", "{b}/runs_ok", "-o", ""], 2, "-o has an empty value"),
    ("servo-out-empty", [*PBVS, "--out="], 2, "--out has an empty value"),
    ("match-empty-image", ["match", *SIFT, "", "{b}/d.png"], 2, "an empty argument after"),
    (
        "match-mask-no-patch",
        [
            "match",
            *SIFT,
            "{b}/d.png",
            "{b}/d.png",
            "--desired-mask",
            "{b}/corner_mask.png",
            "-o",
            "{w}/m.npz",
        ],
        2,
        "corner_mask.png: desired mask covers no patch",
    ),
    ("match-fifo", ["match", *SIFT, "{b}/fifo.png", "{b}/d.png"], 2, "not a regular file"),
    # a gain or dt that overflows the motion: one line, not numpy's SVD error
    ("servo-gain-overflow", [*PBVS, "--gain", "1e308", "-o", "{w}/s"], 2, "non-finite camera"),
    ("servo-dt-overflow", [*PBVS, "--dt", "1e308", "-o", "{w}/s"], 2, "lower the gain or dt"),
    ("servo-dt-inf", [*PBVS, "--dt", "inf", "-o", "{w}/s"], 2, "dt must be a finite number"),
    (
        "servo-settle-inf",
        [*PBVS, "--settle-velocity", "inf", "-o", "{w}/s"],
        2,
        "settle-velocity must be a finite number",
    ),
    (
        "servo-scene-bigint",
        [*PBVS, "--scene", "{b}/scene_bigint.toml", "-o", "{w}/s"],
        2,
        "scene_bigint.toml: not valid TOML (a number with too many digits)",
    ),
    (  # more poses into a directory with a bad line: refused before config.json grows
        "servo-resume-bad-line",
        [*PBVS[:5], "--poses", "2", *PBVS[7:], "-o", "{b}/garbage"],
        2,
        "line 2 is not valid JSON",
    ),
    (
        "match-K-bigint",
        ["match", *SIFT, "{b}/d.png", "{b}/d.png", "--depth", "{b}/depth_ok.npy"]
        + ["--intrinsics", "{b}/K_bigint.json", "-o", "{w}/m.npz"],
        2,
        "K_bigint.json: not valid JSON (a number with too many digits)",
    ),
    ("rotate-rrd-under-file", ["rotate", *SIFT, "--rrd", "{b}/file/r.rrd"], 2, "is a file, not"),
]


def _snapshot(*roots: Path) -> dict[str, tuple[int, int]]:
    """Every file and folder under roots (hidden ones too): path -> (size, mtime_ns)."""
    out = {}
    for root in roots:
        for p in root.rglob("*"):
            st = p.stat()
            out[str(p)] = (0 if p.is_dir() else st.st_size, 0 if p.is_dir() else st.st_mtime_ns)
    return out


#: a guard against a hang, not a speed target: a bad input is refused long before this
HANG_S = 120


@pytest.mark.parametrize("argv, code, needle", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_leaves_nothing(
    argv, code, needle, broken, tmp_path, capfd, monkeypatch
):
    work = tmp_path / "w"
    work.mkdir()
    monkeypatch.chdir(work)  # default outputs (matches.npz, runs/servo, ...) would land here
    args = [a.replace("{b}", str(broken)).replace("{w}", str(work)) for a in argv]
    before = _snapshot(broken, work)

    def hung(*_):  # a reader blocked on a FIFO (or any other wait) fails instead of hanging
        raise TimeoutError(f"vitvs {' '.join(args)}: no answer in {HANG_S} s")

    old = signal.signal(signal.SIGALRM, hung)
    signal.alarm(HANG_S)
    try:
        with pytest.raises(SystemExit) as e:
            main(args)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    err = capfd.readouterr().err
    assert e.value.code == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("vitvs: error: ") and "Traceback" not in err
    assert needle in lines[0], (needle, lines[0])
    assert _snapshot(broken, work) == before


def test_the_cases_cover_every_command():
    commands = {c[1][0] for c in CASES}
    assert commands == {"match", "rotate", "servo-sim", "grasp-sim", "report"}


@pytest.mark.parametrize(
    "unknown, known, prefix, message",
    [
        (
            ["lk_windw"],
            ["lk_window", "lk_levels"],
            "",
            "unknown option(s) lk_windw (did you mean lk_window?)",
        ),
        (
            ["gian"],
            ["gain", "period_s"],
            "control.",
            "unknown option(s) control.gian (did you mean control.gain?)",
        ),
        (["zzz"], ["b", "a"], "", "unknown option(s) zzz; known: a, b"),
        (["zzz"], [str(i) for i in range(31)], "", "unknown option(s) zzz"),
    ],
)
def test_unknown_names_suggest_the_close_name_or_list_the_known(unknown, known, prefix, message):
    from vitvs_cli.errors import unknown_names

    assert unknown_names("option", unknown, known, prefix=prefix) == message


def test_report_gets_past_odd_records_it_can_read(broken, tmp_path, capfd):
    """Records that are not wrong but odd: a run timed at 0 ms per step (once a division by
    zero), configurations differing in alpha where one has none, unreadable trajectories: the
    report is written, with a note per unreadable trajectory and no traceback."""
    rec = _records(broken / "runs_ok")[0]
    d = tmp_path / "in"
    for dt, name in enumerate(("zero_ms", "a1", "a2", "traj_str", "traj_empty"), 2):
        shutil.copytree(broken / "runs_ok", d / name)
        cfg = json.loads((d / name / "config.json").read_text())
        cfg["servo"]["dt"] = 2.0 if name in ("a1", "a2") else float(dt)  # one row each
        if name == "a1":
            cfg["servo"]["alpha"] = 0.5
        if name == "a2":
            cfg["servo"].pop("alpha")
        (d / name / "config.json").write_text(json.dumps(cfg))
    _write_records(d / "zero_ms", [{**rec, "time_per_iteration_ms": {"control_total": 0}}])
    traj = sorted((broken / "runs_ok" / "traj").glob("run_*.npz"))
    assert traj, "the pbvs run wrote no trajectory"
    with np.load(traj[0]) as z:
        arrays = dict(z)
    np.savez(d / "traj_str" / "traj" / traj[0].name, **{**arrays, "poses": np.array(["a"])})
    np.savez(d / "traj_empty" / "traj" / traj[0].name, **{**arrays, "poses": np.zeros((0, 4, 4))})
    with pytest.raises(SystemExit) as e:
        main(["report", str(d), "-o", str(tmp_path / "rep")])
    err = capfd.readouterr().err
    assert e.value.code == 0, err
    assert "Traceback" not in err
    for name in ("traj_str", "traj_empty"):
        assert f"{name}/traj/{traj[0].name}: unreadable trajectory" in err
    assert (tmp_path / "rep" / "index.md").is_file()


@pytest.mark.parametrize("value", [0, -1, True, 1.5, "2", None])
def test_record_every_check_refuses_what_is_not_a_whole_number_of_steps(value):
    """The one check servo-sim's and grasp-sim's runs call (a string reached grasp-sim's `< 1`
    as a TypeError before); numpy integers pass, as other options' do."""
    from vitvs_cli.errors import ConfigError
    from vitvs_cli.runs import check_record_every

    with pytest.raises(ConfigError, match=r"--record-every must be an integer >= 1, got "):
        check_record_every(value)
    check_record_every(3)
    check_record_every(np.int64(3))

"""Issue 13: each defect of the hostile-input audit, one test each (all fail on the old code).

The runner (vitvs_cli.runs.run_batch) is driven by a tiny in-memory experiment here, so that
resume, locking, interrupts and failures are exercised without rendering anything; the CLI
cases use the built-in pair with dense-sift, or pbvs with a few iterations.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from vitvs_cli import runs
from vitvs_cli.cli import main
from vitvs_cli.config import MAX_ROTATION_ANGLES, ViTVSConfig
from vitvs_cli.errors import (
    ConfigError,
    InputFileError,
    OutputFileError,
    RunDirBusyError,
    VitvsWarning,
    WeightsFileError,
)
from vitvs_cli.features.base import Descriptors
from vitvs_cli.ibvs import IbvsConfig
from vitvs_cli.io import (
    dumps,
    read_depth,
    read_image,
    read_jsonl,
    write_all,
    write_image,
    write_json,
)
from vitvs_cli.matching import match_descriptors
from vitvs_cli.records import Record

SIFT = ["--backbone", "dense-sift"]
REPO = Path(__file__).resolve().parents[1]


def run(argv, capfd):
    with pytest.raises(SystemExit) as e:
        main(argv)
    out = capfd.readouterr()
    return e.value.code, out.out, out.err


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def strict_json(text: str):
    """json.loads that refuses NaN / Infinity (as every strict JSON reader does)."""

    def bad(name):
        raise ValueError(f"{name} in JSON")

    return json.loads(text, parse_constant=bad)


# A tiny experiment for the runner ----------------------------------------------------------
@dataclass
class Rec(Record):
    KIND = "test"
    SCHEMA_VERSION = 1
    ID = "run"
    OK = "converged"
    READABLE = ("run", "converged")

    run: int
    converged: bool
    value: float
    iterations: int = 1


class World:
    recordable = False

    def describe(self) -> dict:
        return {"backbone": "none"}

    def close(self) -> None:
        pass


@dataclass
class Exp:
    n: int = 3
    gain: float = 1.0
    fail_at: int | None = None  # raise RuntimeError at this item
    interrupt_at: int | None = None  # raise KeyboardInterrupt at this item
    record_type = Rec
    prefix = "runs"
    label = "test"
    config_keys = ("servo",)
    extend = None

    def items(self):
        return [(i, i) for i in range(self.n)]

    def build_world(self):
        return World()

    def resolved_config(self) -> dict:
        return {"servo": {"gain": self.gain}}

    def run(self, world, item_id, item, recorder=None):
        if item_id == self.fail_at:
            raise RuntimeError("boom")
        if item_id == self.interrupt_at:
            raise KeyboardInterrupt
        return runs.ItemResult(Rec(item_id, True, self.gain * item_id), {"x": np.zeros(2)})

    def open_recorder(self, world, item_id, item, path):  # pragma: no cover - recordable=False
        raise AssertionError


def batch(out, exp, **kw):
    return runs.run_batch(out, exp, record="none", progress=False, **kw)


def log_lines(out: Path) -> list[dict]:
    return [json.loads(s) for s in (out / "runs.jsonl").read_text().splitlines()]


# 1. Ctrl-C -----------------------------------------------------------------------------------
def test_1_interrupt_keeps_finished_runs_and_propagates(tmp_path):
    out = tmp_path / "r"
    with pytest.raises(KeyboardInterrupt):
        batch(out, Exp(n=4, interrupt_at=2))
    assert [r["run"] for r in log_lines(out)] == [0, 1]
    assert (out / "config.json").exists()
    assert not list(out.glob(".*lock"))
    res = batch(out, Exp(n=4))  # the resume runs the rest only
    assert res.skipped == 2 and [r["run"] for r in res.records] == [0, 1, 2, 3]


def test_1_ctrl_c_in_a_command_exits_130_with_one_line(tmp_path, capfd, monkeypatch):
    import vitvs_cli.io as vio

    def interrupted(path):
        raise KeyboardInterrupt

    monkeypatch.setattr(vio, "read_image", interrupted)
    d = tmp_path / "d.png"
    d.write_bytes(b"x")
    code, _, err = run(["match", *SIFT, str(d), str(d), "-o", str(tmp_path / "m.npz")], capfd)
    assert code == 130
    assert "interrupted" in one_line(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.png"]


@pytest.mark.parametrize(
    "sig, code, word, workers",
    [(signal.SIGINT, 130, "interrupted", 1), (signal.SIGTERM, 143, "terminated", 2)],
    ids=["sigint", "sigterm-workers"],
)
def test_1_signal_to_servo_sim_exits_with_one_line_and_keeps_runs(
    tmp_path, sig, code, word, workers
):
    out = tmp_path / "s"
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "vitvs_cli", "servo-sim", "--method", "pbvs", "--poses", "200"]
    cmd += ["--protocol", "strict", "--max-iterations", "40", "--record", "none"]
    cmd += ["--no-progress", "--workers", str(workers), "-o", str(out)]
    # A shell starts a background job (`cmd &`) with SIGINT ignored, and Python then keeps it
    # ignored: a test suite run in the background would see Ctrl-C "lost" (exit 0 after the
    # whole job). The child gets the default disposition back, as a terminal job has it.
    p = subprocess.Popen(
        cmd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    log = out / "runs.jsonl"
    try:
        # poll (no timing asserted) until a run is logged; a loaded machine may take minutes
        # to import and start the job, so the cap is generous (it failed at 60 s under load)
        for _ in range(12000):
            if log.exists() and log.read_bytes().count(b"\n") >= 1 or p.poll() is not None:
                break
            try:
                p.wait(0.05)
            except subprocess.TimeoutExpired:
                pass
        assert p.poll() is None, p.communicate()
        p.send_signal(sig)  # to the main process only: it must stop its workers itself
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == code, err
    assert word in one_line(err.decode())  # one line: no worker's traceback either
    ids = [json.loads(s)["run"] for s in log.read_text().splitlines()]
    assert ids and len(set(ids)) == len(ids) and set(ids) <= set(range(200))
    if workers == 1:  # one process runs them in order; workers log them as they finish
        assert ids == list(range(len(ids)))


# 2. a complete garbage last line -------------------------------------------------------------
def test_2_only_a_partial_last_line_is_skipped(tmp_path):
    f = tmp_path / "runs.jsonl"
    f.write_text('{"run": 0}\n{"run": 1')  # killed mid-line: no newline
    notes: list[str] = []
    assert [r for _, r in read_jsonl(f, notes)] == [{"run": 0}]
    assert len(notes) == 1 and str(f) in notes[0]
    f.write_text('{"run": 0}\ngarbage\n')  # a complete line: not a kill, an error
    with pytest.raises(InputFileError, match=r"runs.jsonl: line 2 is not valid JSON"):
        read_jsonl(f, [])


def test_2_resume_refuses_a_complete_garbage_line(tmp_path):
    out = tmp_path / "r"
    batch(out, Exp(n=2))
    with open(out / "runs.jsonl", "a") as f:
        f.write("garbage\n")
    with pytest.raises(InputFileError, match="line 3"):
        batch(out, Exp(n=4))
    assert (out / "runs.jsonl").read_text().count("\n") == 3  # nothing appended after it


# 3. config.json deleted ----------------------------------------------------------------------
def test_3_runs_without_their_config_are_refused(tmp_path):
    out = tmp_path / "r"
    batch(out, Exp(n=2))
    (out / "config.json").unlink()
    with pytest.raises(InputFileError, match="config.json: missing"):
        batch(out, Exp(n=2, gain=2.0))
    assert not (out / "config.json").exists()
    assert len(log_lines(out)) == 2
    res = batch(out, Exp(n=2, gain=2.0), overwrite=True)
    assert [r["value"] for r in res.records] == [0.0, 2.0]


# 4. tracebacks instead of one line -----------------------------------------------------------
@pytest.mark.parametrize("cmd", [["match", *SIFT], ["rotate", *SIFT], ["servo-sim"]])
def test_4_negative_seed_is_one_line(cmd, tmp_path, capfd):
    code, _, err = run([*cmd, "--seed", "-1", "-o", str(tmp_path / "o.json")], capfd)
    assert code == 2 and "seed" in one_line(err)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda r: r.pop("run"), r"not a test record \(missing run\)"),
        (lambda r: r.pop("converged"), r"\(missing converged\)"),
        (lambda r: r.update(run="2"), "'run' must be an integer"),
        (lambda r: r.update(converged="yes"), "'converged' must be true or false"),
    ],
)
def test_4_bad_records_are_refused_on_resume(edit, needle, tmp_path):
    out = tmp_path / "r"
    batch(out, Exp(n=1))
    rec = log_lines(out)[0]
    edit(rec)
    (out / "runs.jsonl").write_text(json.dumps(rec) + "\n")
    with pytest.raises(InputFileError, match=needle):
        batch(out, Exp(n=2))


def test_4_config_that_is_not_an_object_is_refused(tmp_path):
    out = tmp_path / "r"
    batch(out, Exp(n=1))
    (out / "config.json").write_text("[]\n")
    with pytest.raises(InputFileError, match="expected a JSON object, got list"):
        batch(out, Exp(n=1))


def test_4_an_edited_item_count_is_refused(tmp_path):
    class Grows(Exp):
        extend = "poses"

        def resolved_config(self) -> dict:
            return {"servo": {"gain": self.gain}, "poses": {"n": self.n}}

    out = tmp_path / "r"
    batch(out, Grows(n=1))
    cfg = json.loads((out / "config.json").read_text())
    (out / "config.json").write_text(json.dumps({**cfg, "poses": {"n": "abc"}}))
    with pytest.raises(InputFileError, match=r"config.json: poses.n must be an integer >= 0, got"):
        batch(out, Grows(n=2))
    (out / "config.json").write_text(json.dumps(cfg))
    assert batch(out, Grows(n=2)).skipped == 1
    assert json.loads((out / "config.json").read_text())["poses"] == {"n": 2}


# 5. write all or nothing ---------------------------------------------------------------------
def test_5_write_all_removes_what_it_wrote_when_one_fails(tmp_path):
    def fail():
        raise OutputFileError(tmp_path / "b", "no")

    with pytest.raises(OutputFileError):
        write_all(
            [
                (tmp_path / "a.json", lambda: write_json(tmp_path / "a.json", {})),
                (tmp_path / "b", fail),
            ]
        )
    assert list(tmp_path.iterdir()) == []


def test_5_rotate_leaves_no_json_when_its_rrd_cannot_be_written(tmp_path, capfd):
    (tmp_path / "file").write_text("")
    bad = tmp_path / "file" / "r.rrd"  # under a regular file: cannot be created
    code, _, err = run(["rotate", *SIFT, "-o", str(tmp_path / "r.json"), "--rrd", str(bad)], capfd)
    assert code == 2 and str(bad) in one_line(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


# 6. rotate --angles bound --------------------------------------------------------------------
def test_6_rotation_angles_are_bounded(tmp_path, capfd):
    ViTVSConfig(backbone="dense-sift", rotation_angles=MAX_ROTATION_ANGLES)
    with pytest.raises(ConfigError, match=f"at most {MAX_ROTATION_ANGLES}"):
        ViTVSConfig(backbone="dense-sift", rotation_angles=MAX_ROTATION_ANGLES + 1)
    code, _, err = run(
        ["rotate", *SIFT, "--angles", "100000", "-o", str(tmp_path / "r.json")], capfd
    )
    assert code == 2 and "at most 360" in one_line(err)


# 7. wrong results with exit 0 ----------------------------------------------------------------
def _desc(values: np.ndarray) -> Descriptors:
    return Descriptors(torch.from_numpy(values.astype(np.float32)), (56, 56), 56, 14, 14)


def test_7_featureless_or_nan_descriptors_make_no_pairs():
    rng = np.random.default_rng(0)
    good = rng.normal(size=(1, 4, 4, 8))
    for bad in (np.zeros((1, 4, 4, 8)), np.full((1, 4, 4, 8), np.nan)):
        assert len(match_descriptors(_desc(bad), _desc(good))) == 0
        assert len(match_descriptors(_desc(good), _desc(bad))) == 0
    assert len(match_descriptors(_desc(good), _desc(good))) == 16  # identical: every patch


def test_7_black_pair_has_no_correspondences(tmp_path, capfd):
    black = np.zeros((240, 320, 3), np.uint8)
    for n in ("d.png", "c.png"):
        write_image(tmp_path / n, black)
    j = tmp_path / "m.json"
    argv = ["match", *SIFT, str(tmp_path / "d.png"), str(tmp_path / "c.png")]
    code, out, err = run([*argv, "-o", str(tmp_path / "m.npz"), "--json", str(j)], capfd)
    assert code == 0, err
    doc = strict_json(j.read_text())
    assert doc["pairs"] == 0 and doc["mean_similarity"] is None and doc["similarity"] == []


def test_7_nan_weights_are_refused():
    from vitvs_cli.features.weights import check_state_dict

    sd = {"a": torch.zeros(2, 2), "b": torch.tensor([1.0, float("nan")])}
    with pytest.raises(WeightsFileError, match=r"NaN or infinite values in 1 tensor \(b\)"):
        check_state_dict(sd, {"a": (2, 2), "b": (2,)}, "w.pth", "dinov2_vits14")


@pytest.mark.parametrize("gain", [float("inf"), float("nan"), -1.0])
def test_7_gain_must_be_finite_and_positive(gain):
    with pytest.raises(ConfigError, match="gain"):
        IbvsConfig(gain=gain)
    with pytest.raises(ConfigError, match="gain"):
        ViTVSConfig(backbone="dense-sift", gain=gain)


def test_7_gain_inf_on_the_command_line(tmp_path, capfd):
    code, _, err = run(["match", *SIFT, "--gain", "inf", "-o", str(tmp_path / "m.npz")], capfd)
    assert code == 2 and "finite" in one_line(err)


@pytest.mark.parametrize("value", ["inf", "-inf", "nan"])
def test_7_scene_values_must_be_finite(value, tmp_path):
    from vitvs_cli.sim.scene import DEFAULT_SCENE_FILE, load_scene

    text = Path(DEFAULT_SCENE_FILE).read_text()
    lines = [
        f"width_m = {value}" if ln.strip().startswith("width_m") else ln for ln in text.splitlines()
    ]
    f = tmp_path / "s.toml"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFileError, match="width_m: expected a finite number"):
        load_scene(f)


def test_7_json_outputs_are_strict(tmp_path):
    obj = {"a": float("nan"), "b": [np.float32("inf"), -np.inf], "c": np.array([1.0, np.nan])}
    write_json(tmp_path / "x.json", obj)
    assert strict_json((tmp_path / "x.json").read_text()) == {
        "a": None,
        "b": [None, None],
        "c": [1.0, None],
    }
    runs.append_record(tmp_path / "runs.jsonl", {"run": 0, "err": float("nan")})
    assert strict_json((tmp_path / "runs.jsonl").read_text()) == {"run": 0, "err": None}
    assert dumps(float("inf")) == "null"


def test_7_truncated_jpeg_is_refused(tmp_path, pair):
    ok, buf = cv2.imencode(".jpg", pair[0])
    data = buf.tobytes()
    (tmp_path / "whole.jpg").write_bytes(data)
    assert read_image(tmp_path / "whole.jpg").shape == pair[0].shape
    (tmp_path / "cut.jpg").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputFileError, match="truncated JPEG"):
        read_image(tmp_path / "cut.jpg")
    # data after the end-of-image marker (phones append a video to "motion photos") is fine
    (tmp_path / "motion.jpg").write_bytes(data + b"\x00\x00\x00\x18ftypmp42" + bytes(300))
    np.testing.assert_array_equal(
        read_image(tmp_path / "motion.jpg"), read_image(tmp_path / "whole.jpg")
    )
    # an EXIF-like APP1 segment holding a whole thumbnail JPEG (its own end marker) does not
    # make a cut main image look complete
    thumb = cv2.imencode(".jpg", pair[0][:32, :32])[1].tobytes()
    app1 = b"\xff\xe1" + (len(thumb) + 8).to_bytes(2, "big") + b"Exif\x00\x00" + thumb
    with_thumb = data[:2] + app1 + data[2:]
    (tmp_path / "thumb.jpg").write_bytes(with_thumb)
    assert read_image(tmp_path / "thumb.jpg").shape == pair[0].shape
    (tmp_path / "thumbcut.jpg").write_bytes(with_thumb[: len(with_thumb) // 2])
    with pytest.raises(InputFileError, match="truncated JPEG"):
        read_image(tmp_path / "thumbcut.jpg")
    (tmp_path / "headers.jpg").write_bytes(with_thumb[: len(app1) // 2])
    with pytest.raises(InputFileError, match="truncated JPEG"):
        read_image(tmp_path / "headers.jpg")


def test_images_are_read_upright_as_their_exif_says_rgb_without_alpha(tmp_path):
    from PIL import Image

    a = np.zeros((40, 60, 3), np.uint8)
    a[:10, :20] = (255, 0, 0)  # a red block top-left
    im = Image.fromarray(a)
    exif = im.getexif()
    exif[0x0112] = 6  # "rotate 90 deg clockwise to display", as a phone held upright writes
    im.save(tmp_path / "phone.jpg", exif=exif.tobytes(), quality=95)
    up = read_image(tmp_path / "phone.jpg")
    assert up.shape == (60, 40, 3)  # displayed upright: the red block is now top-right
    assert up[:20, -10:, 0].mean() > 200 and up[:20, -10:, 2].mean() < 50
    assert up[-20:, :10].mean() < 30
    # alpha dropped, colour kept as RGB; 16-bit scaled to 8
    rgba = np.dstack([a, np.full(a.shape[:2], 9, np.uint8)])
    Image.fromarray(rgba).save(tmp_path / "rgba.png")
    np.testing.assert_array_equal(read_image(tmp_path / "rgba.png"), a)
    cv2.imwrite(str(tmp_path / "c16.png"), (a[:, :, ::-1].astype(np.uint16) * 257))
    np.testing.assert_array_equal(read_image(tmp_path / "c16.png"), a)


def test_a_mask_with_alpha_is_read_by_its_alpha_where_it_varies(tmp_path):
    """A cut-out mask (transparent background) marks its foreground by alpha, whatever its
    colour; an RGBA mask of one opacity is read by its colour, as a plain RGB one."""
    from PIL import Image

    from vitvs_cli.io import read_mask

    fg = np.zeros((40, 60), bool)
    fg[10:30, 20:50] = True
    cut = np.zeros((40, 60, 4), np.uint8)
    cut[..., :3] = 255  # white everywhere: only the alpha tells the region
    cut[..., 3] = np.where(fg, 255, 0)
    Image.fromarray(cut).save(tmp_path / "cut.png")
    np.testing.assert_array_equal(read_mask(tmp_path / "cut.png"), fg)
    opaque = np.zeros((40, 60, 4), np.uint8)
    opaque[..., 3] = 255
    opaque[fg, :3] = 255
    Image.fromarray(opaque).save(tmp_path / "opaque.png")
    np.testing.assert_array_equal(read_mask(tmp_path / "opaque.png"), fg)
    for level in (204, 0):  # one opacity everywhere carries no shape: the colour does
        opaque[..., 3] = level
        Image.fromarray(opaque).save(tmp_path / "flat.png")
        np.testing.assert_array_equal(read_mask(tmp_path / "flat.png"), fg)
    grey_alpha = np.dstack([np.full((40, 60), 128, np.uint8), cut[..., 3]])
    Image.fromarray(grey_alpha, mode="LA").save(tmp_path / "la.png")
    np.testing.assert_array_equal(read_mask(tmp_path / "la.png"), fg)


# 8. a failed run leaves no config.json -------------------------------------------------------
def test_8_a_batch_that_fails_before_its_first_item_leaves_nothing(tmp_path):
    out = tmp_path / "r"
    with pytest.raises(RuntimeError):
        batch(out, Exp(n=2, fail_at=0))
    assert not out.exists()
    res = batch(out, Exp(n=2, gain=2.0))  # the corrected re-run is not refused
    assert len(res.records) == 2


def test_8_in_an_existing_directory_only_the_new_config_goes(tmp_path):
    out = tmp_path / "r"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(RuntimeError):
        batch(out, Exp(n=2, fail_at=0))
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    with pytest.raises(RuntimeError):  # after one logged run, the config stays with it
        batch(out, Exp(n=2, fail_at=1))
    assert (out / "config.json").exists() and len(log_lines(out)) == 1


def test_8_servo_sim_gain_inf_then_corrected(tmp_path, capfd):
    out = tmp_path / "s"
    base = ["servo-sim", "--method", "pbvs", "--protocol", "strict", "--poses", "1"]
    base += ["--max-iterations", "3"]
    base += ["--record", "none", "--no-progress", "-o", str(out)]
    code, _, err = run([*base, "--gain", "inf"], capfd)
    assert code == 2 and "gain" in one_line(err)
    assert not out.exists()
    code, _, err = run(base, capfd)
    assert code == 0, err


# 9. smaller ----------------------------------------------------------------------------------
def test_9_write_errors_name_the_given_path(tmp_path, capfd):
    (tmp_path / "file").write_text("")
    bad = tmp_path / "file" / "m.json"
    with pytest.raises(OutputFileError) as e:
        write_json(bad, {})
    assert str(bad) in str(e.value) and f".{bad.name}." not in str(e.value)
    code, _, err = run(["match", *SIFT, "-o", str(tmp_path / "file" / "m.npz")], capfd)
    line = one_line(err)
    assert code == 2 and str(tmp_path / "file" / "m.npz") in line and ".m.npz." not in line


def test_9_libpng_says_nothing_of_its_own(tmp_path, capfd, pair):
    ok, buf = cv2.imencode(".png", pair[0])
    (tmp_path / "cut.png").write_bytes(buf.tobytes()[:2000])
    code, _, err = run(
        ["match", *SIFT, str(tmp_path / "cut.png"), str(tmp_path / "cut.png"), "-o", "x.npz"],
        capfd,
    )
    assert code == 2 and "libpng error" not in err and "cut.png" in one_line(err)


class _NotATensor:
    pass


def test_9_weights_only_advice_is_not_passed_on(tmp_path):
    from vitvs_cli.features.weights import _read_tensor_file

    f = tmp_path / "w.pth"
    torch.save({"a": _NotATensor()}, f)
    with pytest.raises(WeightsFileError) as e:
        _read_tensor_file(f)
    msg = str(e.value)
    assert "weights_only=False" not in msg and "\n" not in msg and "state_dict" in msg


@pytest.mark.parametrize(
    ("option", "warning", "used"),
    [
        (
            ["--layer", "5"],
            "--layer 5 is ignored: backbone dense-sift does not use it "
            "(only dinov2_* backbones do)",
            None,  # dense-sift never uses it: without the option, no warning
        ),
        (
            ["--refine", "none", "--refine-option", "engage_below=2"],
            "--refine-option is ignored with --refine none (nothing refines)",
            ["--refine", "local"],  # with a refine mode it is used: no warning
        ),
    ],
)
def test_9_ignored_options_are_warned_about(tmp_path, capfd, option, warning, used):
    out = ["-o", str(tmp_path / "m.npz")]
    code, _, err = run(["match", *SIFT, *option, *out], capfd)
    assert code == 0 and err.strip() == f"vitvs: warning: {warning}"
    quiet = ["match", *SIFT, *out] if used is None else ["match", *SIFT, *option, *used, *out]
    code, _, err = run(quiet, capfd)
    assert code == 0 and err == ""


def test_9_options_the_method_does_not_use_are_warned_about(tmp_path, capfd):
    m = ["-o", str(tmp_path / "m.npz")]
    code, _, err = run(["match", "--backbone", "orb", "--refine-option", "min_pairs=4", *m], capfd)
    assert code == 0
    assert err.strip() == "vitvs: warning: --refine-option is ignored with --backbone orb " + (
        "(nothing refines)"
    )
    sim = ["servo-sim", "--method", "pbvs", "--protocol", "strict", "--max-iterations", "3"]
    sim += ["--poses", "1", "--no-progress", "-o", str(tmp_path / "r")]
    code, _, err = run([*sim, "--refine-option", "min_pairs=4", "--dvs-gain", "2"], capfd)
    assert code == 0
    assert err.splitlines() == [
        "vitvs: warning: --refine-option is ignored with --method pbvs (nothing refines)",
        "vitvs: warning: --dvs-gain is ignored with --method pbvs (only dvs uses it)",
    ]
    # the ViT-VS front end with another method: named together, once
    extra = ["--backbone", "dense-sift", "--pairs", "30", "--overwrite"]
    code, _, err = run([*sim, *extra], capfd)
    assert code == 0
    assert err.splitlines() == [
        "vitvs: warning: --backbone, --pairs are ignored with --method pbvs (only vitvs uses them)"
    ]
    orb = [*sim[:2], "orb", *sim[3:]]  # a sparse method keeps its K best matches: --pairs counts
    code, _, err = run([*orb, *extra], capfd)
    assert code == 0
    assert err.splitlines() == [
        "vitvs: warning: --backbone is ignored with --method orb (only vitvs uses it)"
    ]


@pytest.mark.parametrize("overwrite", [False, True])
def test_9_stale_temporary_files_are_removed(overwrite, tmp_path):
    out = tmp_path / "r"
    batch(out, Exp(n=1))
    (out / "rrd").mkdir()
    stale = [out / "rrd" / ".run_0001.rrd.abc.rrd", out / "traj" / ".run_0001.npz.abc.npz"]
    for f in stale:
        f.write_text("")
    other = out / "rrd" / ".run_0005.rrd.abc.rrd"  # not this job's item: another shard's
    other.write_text("")
    batch(out, Exp(n=2), overwrite=overwrite)
    assert not any(f.exists() for f in stale)
    assert other.exists() != overwrite


def test_9_a_second_job_into_the_same_directory_is_refused(tmp_path, capfd):
    out = tmp_path / "r"
    batch(out, Exp(n=1))
    with runs.locked(runs.log_file(out, None)):
        with pytest.raises(RunDirBusyError, match="another vitvs job"):
            batch(out, Exp(n=3))
        batch(out, Exp(n=3), shard="1/2")  # a shard has its own log and lock
    assert len(log_lines(out)) == 1
    assert not list(out.glob(".*.lock"))
    assert len(batch(out, Exp(n=3)).records) == 3


def test_9_a_directory_where_the_lock_cannot_be_made_names_the_directory(tmp_path):
    """(A directory this user cannot write is the usual case; root can write anywhere, so a
    folder in the lock file's place stands in for it.)"""
    from vitvs_cli.errors import OutputFileError

    out = tmp_path / "r"
    (out / ".runs.jsonl.lock").mkdir(parents=True)
    with pytest.raises(OutputFileError) as e:
        batch(out, Exp(n=1))
    assert str(e.value).startswith(f"{out}: cannot write (") and ".lock" not in str(e.value)
    assert not (out / "config.json").exists()


def test_9_table1_names_no_backbone_for_classical_methods(tmp_path, capfd):
    s = tmp_path / "s"
    argv = ["servo-sim", "--method", "orb", "--protocol", "strict", "--poses", "1"]
    argv += ["--max-iterations", "2"]
    code, _, err = run([*argv, "--record", "none", "--no-progress", "-o", str(s)], capfd)
    assert code == 0, err
    code, _, err = run(["report", str(s), "-o", str(tmp_path / "rep")], capfd)
    assert code == 0, err
    import csv

    with open(tmp_path / "rep" / "table1.csv", newline="") as f:
        rows = list(csv.DictReader(f))  # labels hold commas ("[strict, bilinear]")
    orb = [r for r in rows if r["method"] == "orb"]
    assert orb and all(r["backbone"] == "" for r in orb)


def test_9_depth_in_millimetres_is_warned_about(tmp_path):
    f = tmp_path / "depth.npy"
    np.save(f, np.full((4, 4), 600.0, np.float32))  # integers are refused (test_11)
    with pytest.warns(VitvsWarning, match=r"depth.npy: median depth 600 m .*millimetres"):
        d = read_depth(f)
    assert d[0, 0] == 600.0  # still read as given: the warning says what to fix
    np.save(f, np.full((4, 4), 0.6, np.float32))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_depth(f)


# 10. a review's probes of the run directory (each one a defect once) --------------------------
def test_10_a_shard_that_logged_nothing_keeps_config_json_another_shard_logged_under(tmp_path):
    out = tmp_path / "r"

    class Killed(Exp):  # shard 0 wrote config.json; shard 1 logs under it; shard 0 is killed
        def run(self, world, item_id, item, recorder=None):
            batch(out, Exp(n=4), shard="1/2")
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        batch(out, Killed(n=4), shard="0/2")
    assert (out / "config.json").exists()
    assert len(batch(out, Exp(n=4)).records) == 4  # and the directory resumes


def test_10_a_shard_that_logged_nothing_keeps_config_json_while_another_holds_its_lock(tmp_path):
    out = tmp_path / "r"
    out.mkdir()
    with runs.locked(runs.log_file(out, (1, 2))):  # shard 1 is running, nothing logged yet
        with pytest.raises(KeyboardInterrupt):
            batch(out, Exp(n=4, interrupt_at=0), shard="0/2")
        assert (out / "config.json").exists()
    with pytest.raises(KeyboardInterrupt):  # alone, an empty start is undone as before
        batch(tmp_path / "alone", Exp(n=4, interrupt_at=0), shard="0/2")
    assert not (tmp_path / "alone").exists()


def test_10_a_run_logged_twice_resumes_with_the_first_line_as_report_reads_it(tmp_path):
    out = tmp_path / "r"
    batch(out, Exp(n=2))
    lines = (out / "runs.jsonl").read_text().splitlines()
    twin = {**json.loads(lines[1]), "converged": False}
    (out / "runs.jsonl").write_text("\n".join([*lines, json.dumps(twin)]) + "\n")
    res = batch(out, Exp(n=2))
    assert [r["converged"] for r in res.records] == [True, True]
    assert any("run 1 logged twice" in n for n in res.notes), res.notes


@pytest.mark.parametrize("value", ["²", "٣", "1_0", "-1", " 2"])
def test_10_record_counts_are_ascii_digits(value):
    with pytest.raises(ConfigError, match="--record must be"):
        runs.check_record(value)
    assert runs.check_record("12") == "12"


@pytest.mark.parametrize("value", ["1_0/2_0", "٣/4", " 0/2", "0/+2"])
def test_10_shards_are_ascii_digits(value):
    with pytest.raises(ConfigError, match="--shard must look like i/n"):
        runs.parse_shard(value)
    assert runs.parse_shard("3/4") == (3, 4)


def test_10_a_refused_resume_names_every_setting_an_option_moved():
    msg = runs.first_difference(
        {"ape_reference": "pbvs", "gain": 1, "protocol": "strict"},
        {"ape_reference": "authors", "gain": 1, "protocol": "authors"},
        "servo",
    )
    assert msg == 'servo.ape_reference: "pbvs" here, "authors" asked; also servo.protocol'


def test_10_a_kill_while_the_recorder_opens_leaves_no_temporary_file(tmp_path):
    rrd = tmp_path / "rrd"
    rrd.mkdir()
    target = rrd / "run_0000.rrd"

    class Opening(Exp):
        def open_recorder(self, world, item_id, item, path):
            (path.parent / f".{path.name}.x1y2.rrd").write_text("")  # the temp, then the kill
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        runs._recorded(Opening(), World(), 0, 0, target)
    assert list(rrd.iterdir()) == []


def test_10_ctrl_c_while_the_command_line_imports_is_one_line_and_130(monkeypatch, capsys):
    import builtins

    import vitvs_cli.__main__ as entry

    real = builtins.__import__

    def interrupted(name, *a, **kw):
        if name == "cli" or name.endswith(".cli"):
            raise KeyboardInterrupt
        return real(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", interrupted)
    with pytest.raises(SystemExit) as e:
        entry.run()
    assert e.value.code == 130
    assert capsys.readouterr().err == "vitvs: interrupted\n"


def test_10_a_lock_file_left_by_a_killed_shard_does_not_keep_config_json(tmp_path):
    out = tmp_path / "r"
    out.mkdir()
    (out / ".runs-shard1of2.jsonl.lock").write_text("")  # SIGKILL leaves it; nobody holds it
    with pytest.raises(KeyboardInterrupt):
        batch(out, Exp(n=4, interrupt_at=0), shard="0/2")
    assert not (out / "config.json").exists()


def test_10_ibvs_round_pixels_must_be_a_bool():
    with pytest.raises(ConfigError, match="round_pixels must be true or false"):
        IbvsConfig(round_pixels="false")


# 11. a README walkthrough's probes (each one a defect once) ----------------------------------
def test_11_a_failed_command_puts_back_the_files_it_replaced(tmp_path):
    old = tmp_path / "a.json"
    old.write_text('{"old": 1}')

    def fail():
        raise OutputFileError(tmp_path / "b", "no")

    with pytest.raises(OutputFileError):
        write_all([(old, lambda: write_json(old, {"new": 1})), (tmp_path / "b", fail)])
    assert json.loads(old.read_text()) == {"old": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]  # no backup left


def test_11_match_keeps_the_earlier_output_when_another_cannot_be_written(tmp_path, capfd):
    out = tmp_path / "m.npz"
    code, _, err = run(["match", *SIFT, "-o", str(out)], capfd)
    assert code == 0
    before = out.read_bytes()
    (tmp_path / "file").write_text("")
    bad = tmp_path / "file" / "j.json"  # under a regular file: cannot be created
    code, _, err = run(["match", *SIFT, "--seed", "7", "-o", str(out), "--json", str(bad)], capfd)
    assert code == 2 and str(bad) in one_line(err)
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "m.npz"]


@pytest.mark.parametrize("link", [False, True])
def test_11_an_output_that_is_an_input_is_refused_before_anything_is_written(tmp_path, capfd, link):
    from vitvs_cli.textures import demo_pair

    d, c, _ = demo_pair()
    write_image(tmp_path / "d.png", d)
    write_image(tmp_path / "c.png", c)
    before = (tmp_path / "c.png").read_bytes()
    viz = tmp_path / "c.png"
    if link:
        viz = tmp_path / "view.png"
        viz.symlink_to(tmp_path / "c.png")
    argv = ["match", str(tmp_path / "d.png"), str(tmp_path / "c.png"), *SIFT, "--viz", str(viz)]
    code, _, err = run(argv + ["-o", str(tmp_path / "m.npz")], capfd)
    assert code == 2 and "--viz names the current image file too" in one_line(err)
    assert (tmp_path / "c.png").read_bytes() == before
    assert not (tmp_path / "m.npz").exists()


def test_11_match_json_onto_its_intrinsics_is_refused(tmp_path, capfd):
    k = {"fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480}
    kf = tmp_path / "K.json"
    kf.write_text(json.dumps(k))
    np.save(tmp_path / "z.npy", np.full((480, 640), 0.6, np.float32))
    argv = ["match", *SIFT, "--depth", str(tmp_path / "z.npy"), "--intrinsics", str(kf)]
    code, _, err = run(argv + ["--json", str(kf), "-o", str(tmp_path / "m.npz")], capfd)
    assert code == 2 and "--json names the --intrinsics file too" in one_line(err)
    assert json.loads(kf.read_text()) == k


def test_11_match_refuses_an_integer_npy_depth_as_the_api_does(tmp_path, capfd):
    k = {"fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480}
    (tmp_path / "K.json").write_text(json.dumps(k))
    np.save(tmp_path / "z.npy", np.full((480, 640), 600, np.int32))  # millimetres
    out = tmp_path / "m.npz"
    argv = ["match", *SIFT, "--depth", str(tmp_path / "z.npy")]
    code, _, err = run(argv + ["--intrinsics", str(tmp_path / "K.json"), "-o", str(out)], capfd)
    assert code == 2 and "z.npy: an integer array (int32) is not metres" in one_line(err)
    assert not out.exists()


def test_11_a_file_that_is_no_npy_says_so(tmp_path):
    (tmp_path / "text.npy").write_text("0.6 0.6\n0.6 0.6\n")
    with pytest.raises(InputFileError, match=r"text.npy: not a .npy array file \(no NumPy header"):
        read_depth(tmp_path / "text.npy")
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(InputFileError, match="obj.npy: holds Python objects") as e:
        read_depth(tmp_path / "obj.npy")
    assert "allow_pickle" not in str(e.value)


def test_11_record_n_below_every_id_warns_before_the_run(tmp_path):
    class Box(Exp):
        def items(self):
            return [(9000 + 1000 * i, i) for i in range(self.n)]

    with pytest.warns(VitvsWarning, match=r"--record 1: no run id is below 1 \(ids 9000..11000\)"):
        runs.run_batch(tmp_path / "r", Box(n=3), record="1", progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        runs.run_batch(tmp_path / "r2", Box(n=3), record="9001", progress=False)


def test_11_an_output_inside_an_input_folder_is_refused_and_a_hard_link_is_not(tmp_path, capfd):
    hf = tmp_path / "hf"
    hf.mkdir()
    (hf / "config.json").write_text("{}")
    out = ["-o", str(tmp_path / "m.npz")]
    argv = ["match", "--backbone", "orb", "--weights", str(hf), "--json", str(hf / "config.json")]
    code, _, err = run(argv + out, capfd)
    assert code == 2 and "--json lies inside the --weights folder" in one_line(err)
    assert (hf / "config.json").read_text() == "{}"
    from vitvs_cli.textures import demo_pair

    d, c, _ = demo_pair()
    write_image(tmp_path / "d.png", d)
    write_image(tmp_path / "c.png", c)
    os.link(tmp_path / "c.png", tmp_path / "hard.png")  # the rename replaces only this name
    before = (tmp_path / "c.png").read_bytes()
    argv = ["match", str(tmp_path / "d.png"), str(tmp_path / "c.png"), "--backbone", "orb"]
    code, _, err = run(argv + ["--viz", str(tmp_path / "hard.png"), *out], capfd)
    assert code == 0, err
    assert (tmp_path / "c.png").read_bytes() == before
    assert (tmp_path / "hard.png").read_bytes() != before

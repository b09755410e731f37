"""The CLI end to end (in-process): outputs, and a one-line error for every kind of bad input."""

import json

import cv2
import numpy as np
import pytest

from vitvs_cli.cli import main
from vitvs_cli.io import write_image
from vitvs_cli.record import read_entities

SIFT = ["--backbone", "dense-sift"]


def run(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    out = capsys.readouterr()
    return e.value.code, out.out, out.err


@pytest.fixture
def files(tmp_path, pair):
    d, c, _ = pair
    write_image(tmp_path / "d.png", d)
    write_image(tmp_path / "c.png", c)
    depth = np.full(c.shape[:2], 600, np.uint16)  # 0.6 m in millimetres
    cv2.imwrite(str(tmp_path / "depth.png"), depth)
    (tmp_path / "K.json").write_text(
        json.dumps(
            {"fx": 502.3016, "fy": 502.3016, "cx": 320, "cy": 240, "width": 640, "height": 480}
        )
    )
    return tmp_path


def assert_one_line_error(code, err, want_code, *needles):
    assert code == want_code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vitvs: error: "), err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], (n, err)


def test_help_lists_all_subcommands(capsys):
    code, out, _ = run(["--help"], capsys)
    assert code == 0
    for cmd in ("match", "rotate", "servo-sim", "grasp-sim", "report"):
        assert cmd in out


def test_match_builtin_pair_writes_every_output(tmp_path, capsys):
    o = tmp_path / "m.npz"
    code, out, err = run(
        [
            "match",
            *SIFT,
            "-o",
            str(o),
            "--json",
            str(tmp_path / "m.json"),
            "--viz",
            str(tmp_path / "m.png"),
            "--rrd",
            str(tmp_path / "m.rrd"),
        ],
        capsys,
    )
    assert code == 0, err
    assert "within one patch" in out and "refine local:" in out  # the default mode
    z = np.load(o)
    n = len(z["desired_px"])  # the refined pairs: of the 24 coarse ones, those that pass
    assert 4 <= n <= 24 and z["desired_px"].shape == (n, 2) and z["similarity"].shape == (n,)
    cfg = json.loads(str(z["config"]))
    assert cfg["config"]["controller"]["backbone"] == "dense-sift"
    doc = json.loads((tmp_path / "m.json").read_text())
    assert len(doc["current_px"]) == n and doc["refine"]["mode"] == "local"
    assert cv2.imread(str(tmp_path / "m.png")).shape[1] == 1280
    ents = read_entities(tmp_path / "m.rrd")
    for e in ("/match/desired/image", "/match/current/points", "/match/pair/lines"):
        assert e in ents
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind


def test_match_with_depth_writes_twist(files, capsys):
    o = files / "m.npz"
    code, out, err = run(
        [
            "match",
            str(files / "d.png"),
            str(files / "c.png"),
            *SIFT,
            "-o",
            str(o),
            "--depth",
            str(files / "depth.png"),
            "--intrinsics",
            str(files / "K.json"),
        ],
        capsys,
    )
    assert code == 0, err
    z = np.load(o)
    assert z["twist"].shape == (6,) and np.any(z["twist"] != 0)
    assert z["error"].shape == (2 * len(z["desired_px"]),)


def test_match_without_depth_at_the_pairs_writes_no_twist(files, capsys):
    depth = np.zeros((480, 640), np.uint16)
    depth[:4, :4] = 600  # valid only in a corner no pair lands in
    cv2.imwrite(str(files / "corner.png"), depth)
    o, j = files / "m.npz", files / "m.json"
    argv = ["match", str(files / "d.png"), str(files / "c.png"), *SIFT, "-o", str(o)]
    argv += ["--json", str(j), "--depth", str(files / "corner.png")]
    code, out, err = run([*argv, "--intrinsics", str(files / "K.json")], capsys)
    assert code == 0, err
    assert "IBVS: unknown_depth (0 of" in out and "corner.png; no twist" in out
    z = np.load(o)
    assert np.isnan(z["twist"]).all()  # no twist was computed: not a zero "stop" command
    doc = json.loads(j.read_text())
    assert doc["twist"] is None and doc["ibvs_ok"] is False


def test_match_of_two_image_sizes_refines_without_a_traceback(files, capsys):
    """A current image cropped smaller than the desired one: the default local refinement
    runs (OpenCV's Lucas-Kanade wants one size: it is given padded images)."""
    c = cv2.imread(str(files / "c.png"))
    cv2.imwrite(str(files / "crop.png"), c[40:440, 60:580])
    argv = ["match", str(files / "d.png"), str(files / "crop.png"), *SIFT]
    code, out, err = run([*argv, "-o", str(files / "m.npz")], capsys)
    assert code == 0, err
    assert "refine local" in out and "Traceback" not in err
    z = np.load(files / "m.npz")
    cur = z["current_px"]
    assert len(cur) > 0 and (cur[:, 0] <= 519).all() and (cur[:, 1] <= 399).all()


def test_match_of_featureless_images_warns_that_it_found_no_pairs(files, capsys):
    write_image(files / "grey.png", np.full((480, 640, 3), 128, np.uint8))
    argv = ["match", str(files / "grey.png"), str(files / "grey.png"), *SIFT]
    code, out, err = run([*argv, "-o", str(files / "m.npz")], capsys)
    assert code == 0, err
    assert "0 pairs" in out and "warning: no pairs" in err
    assert len(np.load(files / "m.npz")["desired_px"]) == 0


def test_rotate_refuses_a_featureless_desired_image_naming_it(files, capsys):
    write_image(files / "grey.png", np.full((480, 640, 3), 128, np.uint8))
    argv = ["rotate", str(files / "grey.png"), str(files / "d.png"), *SIFT]
    code, out, err = run([*argv, "-o", str(files / "r.json")], capsys)
    assert code == 1 and f"{files / 'grey.png'}: desired image: 0 of its" in err
    assert "Traceback" not in err and not (files / "r.json").exists()


def test_rotate_writes_json_and_rrd(files, capsys):
    from vitvs_cli.rotation import rotate_image

    d = cv2.imread(str(files / "d.png"))[:, :, ::-1]
    write_image(files / "r.png", rotate_image(d, 90))
    code, out, err = run(
        [
            "rotate",
            str(files / "d.png"),
            str(files / "r.png"),
            *SIFT,
            "-o",
            str(files / "r.json"),
            "--rrd",
            str(files / "r.rrd"),
        ],
        capsys,
    )
    assert code == 0, err
    doc = json.loads((files / "r.json").read_text())
    assert doc["angle_deg"] == -90.0  # rotating the 90-deg-CCW view back by -90 restores it
    assert set(doc["scores"]) == {"0", "90", "180", "-90"}
    assert "/rotation/scores" in read_entities(files / "r.rrd")


@pytest.mark.parametrize(
    "make_args,code,needles",
    [
        (
            lambda f: ["match", str(f / "nope.png"), str(f / "c.png")],
            2,
            ["nope.png", "file not found"],
        ),
        (
            lambda f: ["match", str(f / "K.json"), str(f / "c.png")],
            2,
            ["K.json", "cannot read as an image"],
        ),
        (lambda f: ["match", str(f / "d.png")], 2, ["give both DESIRED and CURRENT"]),
        (lambda f: ["match", *SIFT, "--size", "300"], 2, ["unsupported input size 300"]),
        (lambda f: ["match", *SIFT, "--size", "532"], 2, ["unsupported input size 532"]),
        (lambda f: ["match", *SIFT, "--bogus"], 2, ["No such option: --bogus"]),
        (lambda f: ["match", *SIFT, "--beta", "9"], 2, ["beta"]),
        (lambda f: ["match", "--backbone", "vgg"], 2, ["unknown backbone 'vgg'"]),
        (
            lambda f: ["match", *SIFT, "--desired-mask", str(f / "empty.png")],
            2,
            ["empty.png", "mask is empty"],
        ),
        (
            lambda f: ["match", *SIFT, "--current-mask", str(f / "small.png")],
            2,
            ["small.png", "mask is 10x10"],
        ),
        (
            lambda f: [
                "match",
                str(f / "d.png"),
                str(f / "c.png"),
                *SIFT,
                "--depth",
                str(f / "small.png"),
                "--intrinsics",
                str(f / "K.json"),
            ],
            2,
            ["small.png", "16-bit"],
        ),
        (
            lambda f: [
                "match",
                str(f / "d.png"),
                str(f / "c.png"),
                *SIFT,
                "--depth",
                str(f / "depth_small.npy"),
                "--intrinsics",
                str(f / "K.json"),
            ],
            2,
            ["depth_small.npy", "depth is 10x10"],
        ),
        (
            lambda f: [
                "match",
                str(f / "d.png"),
                str(f / "c.png"),
                *SIFT,
                "--depth",
                str(f / "depth.png"),
                "--intrinsics",
                str(f / "bad.json"),
            ],
            2,
            ["bad.json", "not valid JSON"],
        ),
        (
            lambda f: [
                "match",
                str(f / "d.png"),
                str(f / "c.png"),
                *SIFT,
                "--depth",
                str(f / "depth.png"),
                "--intrinsics",
                str(f / "nofx.json"),
            ],
            2,
            ["nofx.json", "missing key(s) fx"],
        ),
        (
            lambda f: ["match", *SIFT, "--depth", str(f / "depth.png")],
            2,
            ["--depth and --intrinsics"],
        ),
        (lambda f: ["match", *SIFT, "-o", str(f / "out.txt")], 2, ["out.txt", ".npz"]),
        (lambda f: ["rotate", *SIFT, "--angles", "0"], 2, ["at least 2"]),
        (lambda f: ["rotate", *SIFT, "--angles", "361"], 2, ["--angles", "at most 360"]),
        (
            lambda f: ["grasp-sim", "--mask", "sam", "--backbone", "dense-sift"],
            2,
            ["--mask must be"],
        ),
        (
            lambda f: [
                "match",
                str(f / "d.png"),
                str(f / "c.png"),
                *SIFT,
                "--depth",
                str(f / "empty.npy"),
                "--intrinsics",
                str(f / "K.json"),
            ],
            2,
            ["empty.npy", "not a .npy array file (no NumPy header)"],
        ),
        (
            lambda f: [
                "match",
                str(f / "d.png"),
                str(f / "c.png"),
                *SIFT,
                "--depth",
                str(f / "arch.npy"),
                "--intrinsics",
                str(f / "K.json"),
            ],
            2,
            ["arch.npy", ".npz archive"],
        ),
        (
            lambda f: [
                "match",
                str(f / "d.png"),
                str(f / "c.png"),
                *SIFT,
                "--depth",
                str(f / "depth.png"),
                "--intrinsics",
                str(f / "nan.json"),
            ],
            2,
            ["nan.json", "finite"],
        ),
        (lambda f: ["match", *SIFT, "--stride", "0"], 2, ["unsupported patch stride 0"]),
        (lambda f: ["match", *SIFT, "-o", str(f / "adir.npz")], 2, ["adir.npz"]),
        (lambda f: ["match", "--weights", "random"], 2, ["timing benchmarks only"]),
    ],
)
def test_bad_input_one_line_error(files, capsys, make_args, code, needles):
    cv2.imwrite(str(files / "empty.png"), np.zeros((480, 640), np.uint8))
    cv2.imwrite(str(files / "small.png"), np.full((10, 10), 255, np.uint8))
    np.save(files / "depth_small.npy", np.ones((10, 10)))
    (files / "bad.json").write_text("{fx: 1")
    (files / "nofx.json").write_text('{"fy": 1, "cx": 0, "cy": 0, "width": 640, "height": 480}')
    (files / "nan.json").write_text(
        '{"fx": NaN, "fy": 1, "cx": 0, "cy": 0, "width": 640, "height": 480}'
    )
    (files / "empty.npy").write_bytes(b"")
    with open(files / "arch.npy", "wb") as fh:
        np.savez(fh, a=np.ones(3))
    (files / "adir.npz").mkdir(exist_ok=True)
    before = set(files.iterdir())
    args = make_args(files)
    if args[0] in ("match", "rotate") and "-o" not in args:  # outputs go into the checked folder
        args += ["-o", str(files / ("o.npz" if args[0] == "match" else "o.json"))]
    got, _, err = run(args, capsys)
    assert_one_line_error(got, err, code, *needles)
    assert set(files.iterdir()) == before  # no output, not even a partial one


def test_missing_dinov2_weights_is_a_clear_runtime_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.setenv("VITVS_OFFLINE", "1")
    code, _, err = run(["match", "-o", str(tmp_path / "o.npz")], capsys)
    assert_one_line_error(code, err, 1, "dinov2_vits14")
    assert not (tmp_path / "o.npz").exists()


def test_unreadable_weights_file(tmp_path, capsys):
    bad = tmp_path / "w.pth"
    bad.write_bytes(b"not a checkpoint")
    code, _, err = run(["match", "--weights", str(bad), "-o", str(tmp_path / "o.npz")], capsys)
    assert_one_line_error(code, err, 2, "w.pth")


def test_rotate_fine_roll_finds_the_builtin_pairs_12_degrees(tmp_path, capsys):
    # the built-in pair: the current view is the desired one under a homography with a
    # 12 deg rotation (textures.demo_homography): 0 as the quarter turn, about 12 finer
    out = tmp_path / "r.json"
    argv = ["rotate", *SIFT, "-o", str(out)]
    code, o, err = run(argv, capsys)  # the default
    assert code == 0, err
    doc = json.loads(out.read_text())
    assert doc["angle_deg"] == 0.0 and doc["fine"]["kept"]
    assert doc["roll_deg"] == pytest.approx(12.0, abs=1.5) and "fine roll" in o
    code, o, err = run([*argv, "--no-rotation-fine"], capsys)  # none in the file or the line
    doc = json.loads(out.read_text())
    assert code == 0 and "fine" not in doc and "roll_deg" not in doc and "fine roll" not in o

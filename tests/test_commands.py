"""The scripts in commands/ (benchmarks and experiments, run by hand, not by the tests) still
import what they name from vitvs_cli: a rename in the library must not leave one broken."""

from __future__ import annotations

import ast
import importlib
import importlib.util
import json
from pathlib import Path

import pytest
from conftest import load_script

_SCRIPTS = sorted((Path(__file__).resolve().parents[1] / "commands").glob("*.py"))


def _library_imports(path: Path) -> list[tuple[str, str | None]]:
    """(module, name) for every `from vitvs_cli... import name` and (module, None) for every
    `import vitvs_cli...` in the script, at any depth (imports inside functions count)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("vitvs_cli"):
            out += [(node.module, a.name) for a in node.names]
        elif isinstance(node, ast.Import):
            out += [(a.name, None) for a in node.names if a.name.startswith("vitvs_cli")]
    return out


def test_there_are_scripts_that_use_the_library():
    assert sum(bool(_library_imports(p)) for p in _SCRIPTS) >= 5


@pytest.mark.parametrize("path", _SCRIPTS, ids=lambda p: p.name)
def test_every_name_a_script_imports_from_the_library_exists(path):
    missing = []
    for module, name in _library_imports(path):
        mod = importlib.import_module(module)
        if name is not None and name != "*" and not hasattr(mod, name):
            try:  # a submodule imported by name
                importlib.import_module(f"{module}.{name}")
            except ModuleNotFoundError:
                missing.append(f"{module}.{name}")
    assert not missing, f"{path.name} imports what vitvs_cli no longer has: {missing}"


_SHELL = sorted((Path(__file__).resolve().parents[1] / "commands").glob("*.sh"))


def _cli_flags(*commands: str) -> set[str]:
    import typer

    from vitvs_cli.cli import app

    group = typer.main.get_command(app)
    flags = set()
    for c in commands:
        for p in group.commands[c].params:
            flags |= {*p.opts, *p.secondary_opts}
    return flags


@pytest.mark.parametrize(
    "path", [p for p in _SHELL if "servo-sim" in p.read_text()], ids=lambda p: p.name
)
def test_every_option_a_benchmark_script_passes_exists(path):
    import re

    flags = _cli_flags("servo-sim", "report")
    used = set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", path.read_text()))
    assert used, path
    assert used <= flags, sorted(used - flags)


def test_keep_records_copies_whole_lines_of_each_run_directory(tmp_path):
    import subprocess

    script = Path(__file__).resolve().parents[1] / "commands" / "keep_records.sh"
    out, dest = tmp_path / "out", tmp_path / "dest"
    for name, logs in {
        "a": {"runs.jsonl": b'{"run": 0}\n{"run": 1}\n{"run": 2'},  # run 2 still being written
        "b": {"runs-shard0of2.jsonl": b'{"run": 0}\n', "runs-shard1of2.jsonl": b""},
        "g": {"trials.jsonl": b'{"trial": 3000}\n{"trial": 30'},  # grasp-sim's trials
    }.items():
        (out / name / "traj").mkdir(parents=True)
        (out / name / "traj" / "run_0000.npz").write_bytes(b"x")
        (out / name / "config.json").write_text("{}\n")
        for log, text in logs.items():
            (out / name / log).write_bytes(text)
    (out / "report").mkdir()  # no config.json: not a run directory
    done = subprocess.run(["bash", str(script), str(out), str(dest)], capture_output=True)
    assert done.returncode == 0, done.stderr
    assert sorted(str(p.relative_to(dest)) for p in dest.rglob("*") if p.is_file()) == [
        "a/config.json",
        "a/runs.jsonl",
        "b/config.json",
        "b/runs-shard0of2.jsonl",
        "b/runs-shard1of2.jsonl",
        "g/config.json",
        "g/trials.jsonl",
    ]
    assert (dest / "a" / "runs.jsonl").read_bytes() == b'{"run": 0}\n{"run": 1}\n'
    assert (dest / "b" / "runs-shard0of2.jsonl").read_bytes() == b'{"run": 0}\n'
    assert (dest / "g" / "trials.jsonl").read_bytes() == b'{"trial": 3000}\n'
    bad = subprocess.run(["bash", str(script), str(tmp_path / "nope"), str(dest)])
    assert bad.returncode == 2


def _fake_vitvs(tmp_path: Path, weights: str = "missing") -> Path:
    """A stand-in for the vitvs command that logs its arguments, one call per line."""
    fake = tmp_path / "vitvs"
    fake.write_text(
        "#!/usr/bin/env bash\n"
        f'echo "$*" >> {tmp_path}/calls\n'
        f'[ "$1 $2" = "weights where" ] && echo "{weights} dinov2_vits14"\n'
        "exit 0\n"
    )
    fake.chmod(0o755)
    return fake


def test_table1_runs_the_methods_and_conditions_asked_for(tmp_path):
    import subprocess

    script = Path(__file__).resolve().parents[1] / "commands" / "table1.sh"
    env = {"PATH": "/usr/bin:/bin", "VITVS": str(_fake_vitvs(tmp_path)), "OUT": "o"}
    env |= {"METHODS": "orb pbvs", "CONDITIONS": "authors none clipped", "POSES": "3"}
    done = subprocess.run(["bash", str(script)], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    calls = (tmp_path / "calls").read_text().splitlines()
    rows = [c.split(" -o ")[1].split()[0] for c in calls if c.startswith("servo-sim")]
    # pbvs does not look at the poster: unperturbed only; no weights asked for or looked up
    assert rows == [
        "o/orb-perturbed-authors-authors-bilinear",
        "o/orb-unperturbed-authors-bilinear",
        "o/orb-perturbed-clipped-authors-bilinear",
        "o/pbvs-unperturbed-authors",
    ]
    assert not any(c.startswith("weights") for c in calls)
    assert "--perturb clipped" in calls[2] and "--poses 3" in calls[2]
    assert calls[-1].startswith("report o")
    # pbvs sees no texture: no filter named (servo-sim refuses one), whatever FILTER says
    env |= {"FILTER": "mipmap", "CONDITIONS": "none"}
    (tmp_path / "calls").unlink()
    done = subprocess.run(["bash", str(script)], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    calls = [c for c in (tmp_path / "calls").read_text().splitlines() if c.startswith("servo")]
    assert "--texture-filter mipmap" in calls[0] and "--texture-filter" not in calls[1]
    assert calls[1].split(" -o ")[1].split()[0] == "o/pbvs-unperturbed-authors"


def test_table1_skips_vitvs_rows_without_weights_and_refuses_unknown_names(tmp_path):
    import subprocess

    script = Path(__file__).resolve().parents[1] / "commands" / "table1.sh"
    env = {"PATH": "/usr/bin:/bin", "VITVS": str(_fake_vitvs(tmp_path)), "OUT": "o"}
    done = subprocess.run(
        ["bash", str(script)], env=env | {"METHODS": "vitvs dvs"}, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert "skipping the vitvs rows" in done.stderr
    calls = (tmp_path / "calls").read_text()
    assert "--method dvs" in calls and "--method vitvs" not in calls
    for var, value in (("METHODS", "orb brisk"), ("CONDITIONS", "none wrapped")):
        bad = subprocess.run(
            ["bash", str(script)], env=env | {var: value}, capture_output=True, text=True
        )
        assert bad.returncode == 2 and value.split()[1] in bad.stderr


def test_table1_vitvs_rows_are_the_papers_method_when_weights_are_found(tmp_path):
    import subprocess

    script = Path(__file__).resolve().parents[1] / "commands" / "table1.sh"
    env = {"PATH": "/usr/bin:/bin", "VITVS": str(_fake_vitvs(tmp_path, "found")), "OUT": "o"}
    done = subprocess.run(
        ["bash", str(script)], env=env | {"METHODS": "vitvs"}, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    calls = [c.split() for c in (tmp_path / "calls").read_text().splitlines()]
    rows = [c for c in calls if c[0] == "servo-sim"]
    assert len(rows) == 2  # unperturbed and the authors' perturbation
    for c in rows:
        assert c[c.index("--refine") + 1] == "none" and "--no-rotation-fine" in c
        assert c[c.index("--rotation-score") + 1] == "paper"


def test_photo_rows_vitvs_rows_are_the_papers_method(tmp_path):
    """Both dense-sift rows name every option of the paper's method, so a stored row resumes
    whatever the defaults are (the fine roll, the geometric score)."""
    import subprocess

    script = Path(__file__).resolve().parents[1] / "commands" / "photo_rows.sh"
    poster = tmp_path / "poster.png"
    poster.write_bytes(b"")  # never read: the fake vitvs only logs its arguments
    env = {"PATH": "/usr/bin:/bin", "VITVS": str(_fake_vitvs(tmp_path)), "ROWS": "vitvs"}
    env |= {"OUT": str(tmp_path / "o"), "POSTER": str(poster)}
    done = subprocess.run(["bash", str(script)], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    rows = [c.split() for c in (tmp_path / "calls").read_text().splitlines()]
    assert [c[c.index("-o") + 1].rsplit("/", 1)[1] for c in rows] == [
        "vitvs-dense-sift-authors-bilinear",
        "vitvs-dense-sift-norot-authors-bilinear",
    ]
    assert all(c[c.index("--refine") + 1] == "none" and "--no-rotation-fine" in c for c in rows)
    assert rows[0][rows[0].index("--rotation-score") + 1] == "paper"
    assert "--no-rotation-compensation" in rows[1]  # no turn is scored: config says paper


def test_refine_rows_names_the_fine_roll_rows_and_refuses_a_bad_switch(tmp_path):
    import subprocess

    script = Path(__file__).resolve().parents[1] / "commands" / "refine_rows.sh"
    # the script works from the repository root: its OUT goes under tmp_path, not there
    o, p = str(tmp_path / "o"), str(tmp_path / "p")
    env = {"PATH": "/usr/bin:/bin", "VITVS": str(_fake_vitvs(tmp_path)), "OUT": o}
    env |= {"POSTERS": "builtin", "PERTURBS": "none authors", "MODES": "local"}
    done = subprocess.run(
        ["bash", str(script)], env=env | {"ROTATION_FINE": "1"}, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    calls = [c for c in (tmp_path / "calls").read_text().splitlines() if c.startswith("servo")]
    assert [c.split(" -o ")[1].split()[0] for c in calls] == [
        f"{o}/builtin_none_local_fine",
        f"{o}/builtin_authors_local_fine",
    ]
    assert all("--rotation-fine" in c for c in calls) and "--perturb authors" in calls[1]
    plain = subprocess.run(["bash", str(script)], env=env | {"OUT": p}, capture_output=True)
    assert plain.returncode == 0, plain.stderr
    calls = [c for c in (tmp_path / "calls").read_text().splitlines() if f" -o {p}/" in c]
    # a plain row says so, so that it keeps its meaning whatever the default becomes
    assert len(calls) == 2 and all("--no-rotation-fine" in c.split() for c in calls)
    assert all(c.split()[c.split().index("--rotation-score") + 1] == "paper" for c in calls)
    bad = subprocess.run(
        ["bash", str(script)], env=env | {"ROTATION_FINE": "yes"}, capture_output=True, text=True
    )
    assert bad.returncode == 2 and "ROTATION_FINE" in bad.stderr
    # another score is passed and named, after the fine roll's tag
    g = str(tmp_path / "g")
    geo = env | {"OUT": g, "ROTATION_FINE": "1", "ROTATION_SCORE": "geometric"}
    assert subprocess.run(["bash", str(script)], env=geo, capture_output=True).returncode == 0
    calls = [c.split() for c in (tmp_path / "calls").read_text().splitlines() if f" -o {g}/" in c]
    assert [c[c.index("-o") + 1] for c in calls] == [
        f"{g}/builtin_none_local_fine_geometric",
        f"{g}/builtin_authors_local_fine_geometric",
    ]
    assert all(c[c.index("--rotation-score") + 1] == "geometric" for c in calls)
    bad = subprocess.run(
        ["bash", str(script)], env=env | {"ROTATION_SCORE": "best"}, capture_output=True, text=True
    )
    assert bad.returncode == 2 and "ROTATION_SCORE" in bad.stderr


def test_first_run_ruler_judges_every_run_against_run_0s_rolled_start(tmp_path, capsys):
    from test_report import make_run_dir, record

    from vitvs_cli.config import ServoConfig

    ruler = load_script("first_run_ruler")
    cfg = ServoConfig(method="vitvs", backbone="dense-sift", max_iterations=300)
    recs = [
        record(0, True, 1.0, 0.1, 2.0, 1.0, 1.1, 300, cfg=cfg),  # its own start: 0.5 m
        record(1, False, 40.0, 2.0, 2.0, 1.0, 1.1, 300, cfg=cfg),  # within run 0's bounds
        record(2, True, 60.0, 2.0, 2.0, 1.0, 1.1, 300, cfg=cfg),  # 10% of its own 0.8 m only
        record(3, False, 900.0, 90.0, 2.0, 1.0, 1.1, 50, cfg=cfg),  # its own bound stopped it
        record(4, False, 10.0, 4.5, 2.0, 1.0, 1.1, 300, cfg=cfg),  # rotation over 10% of 40
    ]
    recs[0].update(rolled_start_error_m=0.45, rolled_start_error_deg=40.0)  # not its 0.5 m
    recs[1]["stop_reason"] = recs[4]["stop_reason"] = "max_iterations"
    recs[2].update(initial_error_m=0.8, stop_reason="max_iterations")
    # stopped at the cap by its own bound (2x its 1 cm start), within run 0's 10%
    recs.append(record(5, False, 30.0, 1.0, 2.0, 1.0, 1.1, 300, cfg=cfg))
    recs[5]["initial_error_m"] = 0.01
    d = make_run_dir(tmp_path / "row", cfg, recs + [recs[1]], traj=False)  # run 1 twice
    assert ruler.main([str(d)]) == 0
    out = capsys.readouterr().out
    # per run: 0 and 2; run 0's start (45 mm, 4 deg): 0, 1 and 5; run 3 counted apart
    assert f"| {d} | 6 | 2 | 3 | 45.0 mm, 4.00 deg | 1 |" in out
    make_run_dir(tmp_path / "shard", cfg, recs[1:3], traj=False)  # no run 0
    assert ruler.main([str(tmp_path / "shard")]) == 0
    res = capsys.readouterr()
    assert "no run 0, so no first start; skipped" in res.err and "shard |" not in res.out
    # an older record without the rolled start: the benchmark's run 0 rolled by its turn,
    # 62.36 cm and 47.36 deg from the goal after the nearest quarter turn (90 deg)
    run0 = {k: v for k, v in recs[0].items() if not k.startswith("rolled")}
    run0["rotation"] = {"angle_deg": 90.0}
    config = json.loads((d / "config.json").read_text())
    t, r = ruler.first_run_start(config, run0)
    assert (round(t, 4), round(r, 2)) == (0.6236, 47.36)
    run0["rotation"] = {"angle_deg": 90.0, "roll_deg": 95.0}  # the fine roll's, when there
    assert ruler.first_run_start(config, run0)[1] != pytest.approx(r, abs=1.0)
    run0["rotation"] = None  # no rotation compensation: the sampled start
    assert ruler.first_run_start(config, run0) == (0.5, 60.0)
    orb = ServoConfig(method="orb")
    make_run_dir(tmp_path / "orb", orb, [record(0, True, 1, 0.1, 2, 1, 1.1, 300, cfg=orb)])
    assert ruler.main([str(tmp_path / "orb")]) == 0
    assert "not a vitvs row of --protocol authors; skipped" in capsys.readouterr().err
    assert ruler.main([str(tmp_path / "missing")]) == 2
    assert "missing: not found" in capsys.readouterr().err


def test_screenshots_script_makes_the_recordings_it_shoots(tmp_path):
    """commands/screenshots.py builds its recordings through the CLI (the viewer part needs
    Vulkan and is not run here); the servo and grasp kinds take minutes and are left out."""
    from vitvs_cli.record import read_entities

    out = load_script("screenshots").make_recordings(tmp_path, ("match", "rotate"))
    assert sorted(out) == ["match", "rotate"]
    assert "/match/desired/image" in read_entities(out["match"])
    assert "/rotation/chart/scores" in read_entities(out["rotate"])


def test_coffee_poster_without_scikit_image_says_how_to_get_it(tmp_path, monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "skimage", None)  # import fails as if not installed
    monkeypatch.setitem(sys.modules, "skimage.data", None)
    out = tmp_path / "poster_coffee.png"
    assert load_script("coffee_poster").main([str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "[photo]" in err and "scikit-image" in err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_coffee_poster_writes_the_photo_once(tmp_path):
    pytest.importorskip("skimage")
    import cv2

    out = tmp_path / "sub" / "poster_coffee.png"
    mod = load_script("coffee_poster")
    assert mod.main([str(out)]) == 0
    img = cv2.imread(str(out))
    assert img.shape == (400, 600, 3) and img.std() > 10
    before = out.stat().st_mtime_ns
    assert mod.main([str(out)]) == 0 and out.stat().st_mtime_ns == before  # kept as it is
    assert sorted(p.name for p in out.parent.iterdir()) == ["poster_coffee.png"]
    assert mod.main([]) == 2
    # the pixels of the stored `coffee` rows (so their records resume on this poster)
    from vitvs_cli.sim.scene import SceneConfig

    root = Path(__file__).resolve().parents[1]
    stored = root / "assets" / "measured" / "refine" / "coffee_none_local" / "config.json"
    want = json.loads(stored.read_text())["scene"]["poster_image_sha256"]
    assert SceneConfig().with_overrides(poster_image=out).poster_sha256() == want


def test_exp_harsh_seeded_textures_runs_a_perturbed_row_on_per_run_seeds(tmp_path):
    """--seeded-textures replaces the authors' texture stream with per-run seeded textures;
    servo-sim asks the stream for get_detailed (texture and wrapped share), which the
    replacement once lacked, so every perturbed run failed."""
    import subprocess
    import sys

    from vitvs_cli.runs import item_seed
    from vitvs_cli.sim.perturb import out_of_range_fraction, perturb_float
    from vitvs_cli.sim.scene import SceneConfig

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "o"
    argv = ["--method", "orb", "--poses", "1", "--max-iterations", "300", "--protocol", "authors"]
    argv += ["--perturb", "authors", "--record", "none", "--no-progress", "-o", str(out)]
    done = subprocess.run(
        [sys.executable, str(root / "commands" / "exp_harsh.py"), "--seeded-textures", "--"]
        + ["servo-sim", *argv],
        capture_output=True,
        text=True,
        env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(root), "OMP_NUM_THREADS": "1"},
    )
    assert done.returncode == 0, done.stderr
    (rec,) = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
    img, _ = perturb_float(SceneConfig().load_texture(), item_seed(1_000_003, 0))
    assert rec["perturb_wrapped_fraction"] == pytest.approx(out_of_range_fraction(img))


def test_frame_rate_times_the_papers_loop_unless_told(tmp_path):
    """Its dense rows pass refine none (the library's default refine mode is local since
    2026-12-18) and record it, and the mode is part of the key that skips timed rows."""
    import argparse

    fr = load_script("frame_rate")
    args = argparse.Namespace(models=["s"], sizes=[224], betas=[0], baselines=["orb", "dense-sift"])
    rows = fr.configurations(argparse.Namespace(**vars(args), refine="none"))
    assert [r["refine"] for r in rows] == ["none", None, "none"]
    local = fr.configurations(argparse.Namespace(**vars(args), refine="local"))
    mach = {"machine": {"description": "m"}, "device": "cpu"}
    assert fr._key(rows[0] | mach) != fr._key(local[0] | mach)


def test_screenshots_grasp_scene_is_test_grasps_close_start(tmp_path):
    """The grasp screenshot's scene file gets the close start of tests/test_grasp.py; the old
    text replacements stopped matching when grasp.toml changed and the full scene was shot."""
    from vitvs_cli.sim.grasp.scene import default_scene, load_grasp_scene

    root = Path(__file__).resolve().parents[1]
    text = (root / "assets" / "scenes" / "grasp.toml").read_text()
    (tmp_path / "grasp.toml").write_text(load_script("screenshots").close_start_scene(text))
    got = load_grasp_scene(tmp_path / "grasp.toml").to_dict()
    s = default_scene("grasp")
    s = s.with_overrides("placement", x_m=(0.49, 0.51), y_m=(-0.02, 0.02), yaw_deg=(-8.0, 8.0))
    want = s.with_overrides("start", camera_xyz_m=(0.53, 0.03, 0.36), camera_yaw_deg=6.0).to_dict()
    assert got["placement"] == want["placement"] and got["start"] == want["start"]
    assert got["placement"] != default_scene("grasp").to_dict()["placement"]
    with pytest.raises(SystemExit, match="camera_yaw_deg"):
        load_script("screenshots").close_start_scene(text.replace("camera_yaw_deg", "yaw_cam"))


def test_exp_harsh_refuses_workers_its_patches_cannot_reach():
    harsh = load_script("exp_harsh")
    for argv in (["--workers", "2"], ["--workers=2"]):
        with pytest.raises(SystemExit, match="--workers 1"):
            harsh.main(["--seeded-textures", "--", "servo-sim", *argv])

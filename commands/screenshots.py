"""Screenshots of one recording of each kind, taken with rerun's own native viewer, headless.

    apt-get install -y mesa-vulkan-drivers     # once (Debian / Ubuntu): Vulkan on the CPU
    python commands/screenshots.py [--out assets/screenshots] [--keep DIR]

Makes match.rrd and rotate.rrd (the built-in pair, dense-sift backbone), a servo-sim run (ORB,
pose 0 of the paper's set) and a grasp-sim trial (the CI-sized close start, TinyRenderer), opens
each in rerun's own viewer run headless (`rerun --headless --renderer vulkan`, Mesa's lavapipe:
no GPU or X server needed) at 1600x1000, saves its screenshot through
rerun.experimental.ViewerClient and writes <kind>.png (128 colours) under --out. Offline; about
two minutes of CPU. The viewer binary is the one of the installed rerun-sdk.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SIZE = "1600x1000"


def _cli(*argv: str) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    subprocess.run([sys.executable, "-m", "vitvs_cli", *argv], check=True, env=env)


def make_recordings(d: Path, kinds=("match", "rotate", "servo", "grasp")) -> dict[str, Path]:
    """One .rrd of each kind under d."""
    out = {}
    if "match" in kinds:
        out["match"] = d / "match.rrd"
        _cli(
            "match", "--backbone", "dense-sift", "-o", str(d / "m.npz"), "--rrd", str(out["match"])
        )
    if "rotate" in kinds:
        out["rotate"] = d / "rotate.rrd"
        _cli(
            "rotate",
            "--backbone",
            "dense-sift",
            "-o",
            str(d / "r.json"),
            "--rrd",
            str(out["rotate"]),
        )
    if "servo" in kinds:
        out["servo"] = _servo(d / "servo.rrd")
    if "grasp" in kinds:
        out["grasp"] = _grasp(d)
    return out


def _servo(path: Path) -> Path:
    # servo: pose 0 of the paper's set through the CLI, as a user records it (ORB, defaults)
    d = path.with_suffix("")
    shutil.rmtree(d, ignore_errors=True)  # servo-sim would skip a run already done
    _cli(
        "servo-sim", "--method", "orb", "--poses", "1", "--record", "all", "--no-progress",
        "-o", str(d),
    )  # fmt: skip
    return next((d / "rrd").glob("*.rrd"))  # the one run


def close_start_scene(text: str) -> str:
    """grasp.toml's text with tests/test_grasp.py's close start (placement and start camera)."""
    for key, value in (  # test_grasp._close_start's overrides, whatever the file's values
        ("x_m", "[0.49, 0.51]"),
        ("y_m", "[-0.02, 0.02]"),
        ("yaw_deg", "[-8.0, 8.0]"),
        ("camera_xyz_m", "[0.53, 0.03, 0.36]"),
        ("camera_yaw_deg", "6.0"),
    ):
        text, n = re.subn(rf"^{key} = .*$", f"{key} = {value}", text, flags=re.MULTILINE)
        if n != 1:  # the scene file changed shape: say so rather than shoot the full scene
            raise SystemExit(f"screenshots: grasp.toml has {n} lines '{key} = ...', expected 1")
    return text


def _grasp(d: Path) -> Path:
    # grasp: the CI-sized trial of tests/test_grasp.py, through the CLI
    text = close_start_scene((ROOT / "assets" / "scenes" / "grasp.toml").read_text())
    (d / "grasp.toml").write_text(text)
    g = d / "grasp"
    shutil.rmtree(g, ignore_errors=True)  # grasp-sim would skip a trial already done
    _cli(
        "grasp-sim", "--scene", str(d / "grasp.toml"), "--backbone", "dense-sift",
        "--instances", "car_red", "--trials", "1", "--renderer", "tiny", "--record", "all",
        "--no-progress", "-o", str(g),
    )  # fmt: skip
    return next((g / "rrd").glob("trial_*.rrd"))  # the one trial (ids are per instance)


def screenshot(rrd: Path, png: Path, port: int = 9897, wait_s: float = 8.0) -> None:
    """rrd opened in rerun's headless viewer (1600x1000), saved as a 128-colour PNG."""
    import rerun_cli
    from PIL import Image
    from rerun.experimental import ViewerClient

    rerun = str(Path(rerun_cli.__file__).parent / "rerun")  # the viewer itself, not a wrapper
    raw = png.with_suffix(".raw.png").resolve()
    env = {**os.environ, "XDG_RUNTIME_DIR": tempfile.mkdtemp(prefix="xdg-")}
    argv = [rerun, "--headless", "--renderer", "vulkan", "--window-size", SIZE]
    argv += ["--port", str(port), "--hide-welcome-screen"]
    viewer = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        client = None
        for _ in range(120):
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                client.get_state()
                break
            except Exception:  # noqa: BLE001 - the viewer is still starting
                client = None
                time.sleep(0.5)
        if client is None:
            raise RuntimeError("the headless rerun viewer did not start")
        opened = client.open(str(rrd.resolve()))
        if not opened.store_ids:
            raise RuntimeError(f"the viewer did not open {rrd}")
        time.sleep(wait_s)  # let it load every chunk and paint
        client.save_screenshot(str(raw))
    finally:
        viewer.terminate()
        viewer.wait(timeout=30)
    im = Image.open(raw).convert("RGB").quantize(128, dither=Image.Dither.NONE)
    im.save(png, optimize=True)
    raw.unlink()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "assets" / "screenshots")
    ap.add_argument("--keep", type=Path, help="keep the recordings in this directory")
    ap.add_argument("--only", nargs="*", help="kinds to shoot (default: all)")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        d = a.keep or Path(tmp)
        d.mkdir(parents=True, exist_ok=True)
        kinds = a.only or ("match", "rotate", "servo", "grasp")
        for kind, rrd in make_recordings(d, kinds).items():
            png = a.out / f"{kind}.png"
            screenshot(rrd, png)
            print(f"wrote {png} ({png.stat().st_size // 1024} KB)")


if __name__ == "__main__":
    main()

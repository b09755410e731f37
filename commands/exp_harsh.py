"""Experiment driver for issue 10 section 4 (why servo-sim is harsher than the authors'
Gazebo benchmark). NOT part of the product: it monkeypatches servo-sim for one process and then
runs the ordinary CLI, so every hypothesis is a named switch here, not a change in vitvs_cli.
The patches reach this process only: servo-sim must run with --workers 1 (refused otherwise).

    PYTHONPATH=$PWD python commands/exp_harsh.py [SWITCHES] -- servo-sim --method orb ...

Switches (each is one hypothesis):
  --gazebo-light G    multiply every rendered image by G and clip to 255 (Gazebo's lambert
                      lighting of the authors' world brightens the poster ~1.32x, measured on
                      their goalrgb.jpg, and saturates the highlights)
  --camera-noise S    add N(0, S) grey levels per pixel and frame (their camera: stddev 0.007
                      of full scale = 1.785 levels), clipped and rounded
  --goal-jpeg Q       the desired view goes through JPEG quality Q (their goalrgb.jpg: q95)
  --orb-features N    the ORB budget of the "authors" feature preset (theirs: 1000)
  --seeded-textures   --perturb under --protocol authors draws a texture per run from a
                      per-run seed (sim/perturb.perturb, the "independent reference" way)
                      instead of the authors' texture stream
  --divergence F[@I]  the authors' rules with divergence at F x the initial translation error,
                      checked from iteration I on (theirs: 5@1 classical; strict: 2@1)
"""

from __future__ import annotations

import argparse
import sys

import cv2
import numpy as np


def main(argv: list[str]) -> None:
    if "--" not in argv:
        raise SystemExit("usage: exp_harsh.py [switches] -- servo-sim ...")
    i = argv.index("--")
    p = argparse.ArgumentParser()
    p.add_argument("--gazebo-light", type=float, default=None)
    p.add_argument("--camera-noise", type=float, default=0.0)
    p.add_argument("--goal-jpeg", type=int, default=None)
    p.add_argument("--orb-features", type=int, default=None)
    p.add_argument("--seeded-textures", action="store_true")
    p.add_argument("--divergence", default=None)
    a = p.parse_args(argv[:i])
    rest = argv[i + 1 :]
    workers = [rest[k + 1] for k, x in enumerate(rest[:-1]) if x == "--workers"]
    workers += [x.split("=", 1)[1] for x in rest if x.startswith("--workers=")]
    if any(w != "1" for w in workers):
        # the switches patch this process only; spawned workers would import vitvs_cli afresh
        raise SystemExit("exp_harsh: servo-sim must run with --workers 1 (patches stay here)")

    from vitvs_cli.sim import poster as poster_mod

    if a.gazebo_light or a.camera_noise or a.goal_jpeg:
        base = poster_mod.PosterRenderer.render
        rng = np.random.default_rng(12345)

        def render(self, T_world_cam, texture=None, grey=False):
            frame = base(self, T_world_cam, texture=texture, grey=grey)
            x = frame.image.astype(np.float32)
            if a.gazebo_light:
                x = np.clip(x * a.gazebo_light, 0, 255)
            if a.camera_noise:
                x = np.clip(x + rng.normal(0.0, a.camera_noise, x.shape), 0, 255)
            x = np.rint(x).astype(np.uint8)
            is_goal = np.array_equal(np.asarray(T_world_cam), self.scene.T_world_desired)
            if a.goal_jpeg and is_goal:
                ok, buf = cv2.imencode(".jpg", x, [cv2.IMWRITE_JPEG_QUALITY, a.goal_jpeg])
                x = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
            frame.image = x
            return frame

        poster_mod.PosterRenderer.render = render

    if a.orb_features:
        from vitvs_cli.features import sparse

        sparse.AUTHORS_MAX_FEATURES["orb"] = a.orb_features

    if a.seeded_textures:
        from vitvs_cli.sim import servo_run
        from vitvs_cli.sim.perturb import out_of_range_fraction, perturb_float, to_uint8

        class Seeded:
            """AuthorsTextures' interface (get, get_detailed) over per-run seeded textures."""

            def __init__(self, texture, mode, seed):
                self.texture, self.mode, self.seed = texture, mode, seed

            def get_detailed(self, k):
                # the seed --protocol strict gives run k (servo_run.run_one)
                img, _ = perturb_float(self.texture, servo_run.strict_perturb_seed(self.seed, k))
                return to_uint8(img, self.mode), out_of_range_fraction(img)

            def get(self, k):
                return self.get_detailed(k)[0]

        def authors_textures(self):
            return Seeded(self.texture, self.cfg.perturb, self.cfg.seed)

        servo_run.World.authors_textures = authors_textures

    if a.divergence:
        from dataclasses import replace

        from vitvs_cli.sim import protocol

        f, _, frm = a.divergence.partition("@")
        base_rules = protocol.rules

        def rules(*args, **kw):
            r = base_rules(*args, **kw)
            if r.protocol != "authors":
                return r
            return replace(r, divergence_factor=float(f), divergence_from=int(frm or 1))

        protocol.rules = rules

    from vitvs_cli.cli import main as cli_main

    cli_main(argv[i + 1 :])


if __name__ == "__main__":
    main(sys.argv[1:])

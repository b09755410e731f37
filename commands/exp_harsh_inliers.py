"""Issue 10 experiment: how many of the 24 ORB pairs at each start pose are correct (within 5 px
of the true match through the poster homographies), per texture/filter/post-processing variant.

    PYTHONPATH=$PWD python commands/exp_harsh_inliers.py POSTER|builtin N \
        [tex:filter:post:nfeatures ...]

tex: clean, authors (the authors stream, wrap), clipped, seeded (per-pose seeds, wrap);
post: none or any of gain, noise, jpeg joined by "+" (see commands/exp_harsh.py). Not a test."""

import sys

import cv2
import numpy as np

from vitvs_cli.features.sparse import SparseMatcher
from vitvs_cli.sim.perturb import AuthorsTextures, perturb
from vitvs_cli.sim.poses import benchmark_poses
from vitvs_cli.sim.poster import PosterRenderer
from vitvs_cli.sim.scene import SceneConfig
from vitvs_cli.sim.servo_run import strict_perturb_seed

poster = sys.argv[1] if len(sys.argv) > 1 else "/tmp/authors_poster.png"
N = int(sys.argv[2]) if len(sys.argv) > 2 else 20
scene = SceneConfig(poster_image=None if poster == "builtin" else poster)
tex = scene.load_texture()
poses = benchmark_poses(N, seed=41)
Tg = scene.T_world_desired
wrap = AuthorsTextures(tex, mode="authors")
clip = AuthorsTextures(tex, mode="clipped")
texs = {
    "clean": [tex] * N,
    "authors": [wrap.get(i) for i in range(N)],
    "clipped": [clip.get(i) for i in range(N)],
    # servo-sim's per-run seeds under --protocol strict (seed 0), as exp_harsh --seeded-textures
    "seeded": [perturb(tex, strict_perturb_seed(0, i), mode="authors") for i in range(N)],
}
GAIN, NOISE = 1.32, 0.007 * 255


def post(img, rng, kind, goal=False):
    if kind == "none":
        return img
    x = img.astype(np.float32)
    if "gain" in kind:
        x = np.clip(x * GAIN, 0, 255)
    if "noise" in kind:
        x = np.clip(x + rng.normal(0, NOISE, x.shape), 0, 255)
    x = np.rint(x).astype(np.uint8)
    if goal and "jpeg" in kind:
        ok, b = cv2.imencode(".jpg", x, [cv2.IMWRITE_JPEG_QUALITY, 95])
        x = cv2.imdecode(b, cv2.IMREAD_GRAYSCALE)
    return x


def run(texkind, filt, postkind, nfeat=1000, tol=5.0):
    r = PosterRenderer(scene, tex, texture_filter=filt)
    rng = np.random.default_rng(0)
    goal = post(r.render(Tg, grey=True).image, rng, postkind, goal=True)
    m = SparseMatcher("orb", 24, max_features=nfeat, features="authors")
    dg = m.detect(goal)
    Hg = r.homography(Tg)
    out = []
    for i in range(N):
        ri = r.with_texture(texs[texkind][i])
        T = poses[i]
        cur = post(ri.render(T, grey=True).image, rng, postkind)
        c = m.match_features(dg, m.detect(cur))
        Hc = ri.homography(T)
        G = Hg @ np.linalg.inv(Hc)
        q = np.column_stack([c.current_px, np.ones(len(c.current_px))]) @ G.T
        true = q[:, :2] / q[:, 2:]
        err = np.linalg.norm(np.round(c.desired_px) - true, axis=1)
        out.append(int((err < tol).sum()))
    return out


variants = [
    (a, b, c, d)
    for a, b, c, d in [
        ("clean", "bilinear", "none", 1000),
        ("authors", "bilinear", "none", 1000),
        ("authors", "mipmap", "none", 1000),
        ("clipped", "bilinear", "none", 1000),
        ("clipped", "mipmap", "none", 1000),
        ("seeded", "bilinear", "none", 1000),
        ("authors", "bilinear", "gain", 1000),
        ("authors", "bilinear", "gain+noise+jpeg", 1000),
        ("authors", "mipmap", "gain+noise+jpeg", 1000),
        ("authors", "bilinear", "none", 2000),
        ("authors", "mipmap", "gain+noise+jpeg", 2000),
    ]
]
if len(sys.argv) > 3:
    variants = [tuple(v.split(":")[:3]) + (int(v.split(":")[3]),) for v in sys.argv[3:]]
for v in variants:
    res = run(*v)
    print(
        f"{':'.join(map(str, v)):40s} inliers/24 {res}  mean {np.mean(res):.1f}  "
        f"runs<=12: {sum(x <= 12 for x in res)}",
        flush=True,
    )

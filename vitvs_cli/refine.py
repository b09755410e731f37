"""Coarse-to-fine: refine the patch-grid correspondences of the dense matcher to sub-pixel ones.

The dense matcher places every pair on the patch grid (14 px of the S x S input, about 29 x 22
image px for 640 x 480 at S = 308), so near the goal the feature error is quantised and the
servo stops where the best buddies stop changing. A refinement stage keeps the ViT (or
dense-SIFT) pairs for what they are good at -- the gating: which part of the current image shows
which part of the desired one -- and adds precision on top. Modes (`RefineConfig.mode`):

    none      the coarse pairs unchanged (the paper's method)
    subpatch  sub-patch peak of the similarity around each best buddy (3 x 3 neighbourhood,
              quadratic fit or soft-argmax), in both images; no image access, no extra pass
    stride    a second dense pass with overlapping patches (stride 7) of the current image;
              each coarse pair re-matched on that finer grid within +-1 patch of its coarse
              point (the coarse pair does the gating), then the sub-cell peak fitted
    local     each coarse pair's current point refined photometrically: pyramidal Lucas-Kanade
              from the desired point (forward-backward checked) or NCC template matching of the
              desired neighbourhood within +-1 patch; pairs failing their test are dropped
    guided    SIFT / AKAZE keypoints matched only within a radius of where a homography fitted
              robustly (RANSAC) to the coarse pairs predicts them

Hand-over rules, the same for every mode, and each decision is in `RefineResult.status`:
    "off"       mode none: the coarse pairs.
    "waiting"   the coarse feature error (median |current - desired| of the coarse pairs, in
                patches) is above `engage_below`: the coarse pairs.
    "refined"   the fine pairs.
    "fallback:<reason>"  the fine stage lost the pairs (fewer than `min_pairs` passed its own
                tests, or their median disagreement with the coarse prediction is above
                `max_disagreement`, or the coarse homography failed): the coarse pairs, so the
                refinement never leaves the controller with less than the coarse method had.

Distances between a fine point and its coarse prediction are measured in patches of the coarse
grid, per axis (du / patch width in px, dv / patch height in px), so thresholds do not depend
on the image size or the input size.

Pixels are (u, v) = (column, row), (0, 0) at the centre of the top-left pixel.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from .config import StrictConfig, check_integer, check_number
from .errors import ConfigError, ShapeError
from .features import DenseExtractor
from .features.base import Descriptors
from .matching import Correspondences

REFINE_MODES = ("none", "subpatch", "stride", "local", "guided")
SUBPATCH_FITS = ("quadratic", "softargmax")
SUBPATCH_SIDES = ("both", "current")
LOCAL_METHODS = ("lk", "ncc")
GUIDED_KEYPOINTS = ("sift", "akaze")
FINE_STRIDES = (1, 2, 7)  # divisors of the 14 px patch, finer than the coarse grid


# --------------------------------------------------------------------------- configuration


def _number(name: str, value, lo: float, hi: float = math.inf, lo_open: bool = False) -> None:
    check_number("refine", name, value, lo, hi, lo_open)


def _integer(name: str, value, lo: int, hi: int | None = None) -> None:
    check_integer("refine", name, value, lo, hi)


def _choice(name: str, value, allowed: tuple) -> None:
    if value not in allowed:
        raise ConfigError(f"refine: unknown {name} {value!r}; expected one of {', '.join(allowed)}")


@dataclass(frozen=True)
class RefineConfig(StrictConfig):
    """The refinement stage. Distances are in patches of the coarse grid (see the module).

    Hand-over (every mode):
        engage_below: refine only when the coarse feature error (median pair displacement,
            patches) is at most this; None = always (None, not inf, keeps the
            configuration valid JSON in run logs).
        min_pairs: fewer fine pairs than this -> fall back to the coarse pairs (>= 3, the
            least the control law takes).
        max_shift: local drops a fine point farther than this from its coarse point; stride
            searches the fine cells within this of it (subpatch moves a point by at most
            half a grid cell and guided keeps keypoints within guide_radius, so neither
            needs it).
        max_disagreement: median distance of the fine points to their coarse predictions
            above this -> fall back.
        num_pairs: fine pairs returned, drawn at random (seeded) from those that passed;
            0 = as many as the coarse pairs.
    subpatch: subpatch_fit "quadratic" (Newton step of a quadratic through the 3 x 3
        neighbourhood, like SIFT's keypoint refinement) or "softargmax" (temperature
        softargmax_temperature on the cosine similarity); subpatch_side "both" (refine the
        point in both images and take the midpoints) or "current".
    stride: fine_stride, the stride of the second pass (7 = half-overlapping patches);
        stride_subpatch: also fit the sub-cell peak on the fine grid (as subpatch does).
    local: local_method "lk" (pyramidal Lucas-Kanade, lk_window px, lk_levels pyramid levels,
        forward-backward error at most max_fb_error px) or "ncc" (template of one patch, peak
        correlation at least min_ncc and at least min_ncc_margin above the best correlation
        3 px or more from the peak (no edge or repeated pattern), searched within +-max_shift
        patches; with ncc_polish a single-level Lucas-Kanade run from the NCC peak gives the
        sub-pixel position where it converges, since a parabola through NCC values is biased
        towards whole pixels);
        local_median: median filter (px, 0 = off) of both images first, against impulse noise.
    guided: keypoints "sift" or "akaze"; guide_radius (patches) around the prediction;
        ratio (Lowe's test among the keypoints inside the radius); coarse_ransac (patches,
        reprojection threshold of the coarse homography; fewer than min_pairs coarse inliers
        -> fall back, "no_homography": the coarse pairs do not agree on one plane).
    local and guided: fine_ransac_px, a final consistency check: fine pairs farther than this
        (px) from a RANSAC homography of the fine pairs are dropped; 0 = off (a scene far from
        planar, seen from far from the goal, has parallax a homography does not explain).
    """

    config_name = "refine"

    mode: str = "none"
    engage_below: float | None = None
    min_pairs: int = 8
    max_shift: float = 1.0
    max_disagreement: float = 0.75
    num_pairs: int = 0
    subpatch_fit: str = "quadratic"
    subpatch_side: str = "both"
    softargmax_temperature: float = 0.02
    fine_stride: int = 7
    stride_subpatch: bool = True
    local_method: str = "ncc"
    local_median: int = 3
    ncc_polish: bool = True
    lk_window: int = 21
    lk_levels: int = 3
    max_fb_error: float = 0.5
    min_ncc: float = 0.8
    min_ncc_margin: float = 0.02
    keypoints: str = "sift"
    guide_radius: float = 1.0
    ratio: float = 0.8
    coarse_ransac: float = 1.0
    fine_ransac_px: float = 2.0

    def __post_init__(self) -> None:
        _choice("mode", self.mode, REFINE_MODES)
        if self.engage_below is not None:
            _number("engage_below", self.engage_below, 0.0, lo_open=True)
        _integer("min_pairs", self.min_pairs, 3)
        _number("max_shift", self.max_shift, 0.0, 10.0, lo_open=True)
        _number("max_disagreement", self.max_disagreement, 0.0, lo_open=True)
        _integer("num_pairs", self.num_pairs, 0)
        _choice("subpatch_fit", self.subpatch_fit, SUBPATCH_FITS)
        _choice("subpatch_side", self.subpatch_side, SUBPATCH_SIDES)
        _number("softargmax_temperature", self.softargmax_temperature, 0.0, 10.0, lo_open=True)
        if self.fine_stride not in FINE_STRIDES or isinstance(self.fine_stride, bool):
            raise ConfigError(
                f"refine: fine_stride must be one of {', '.join(map(str, FINE_STRIDES))} "
                f"(a divisor of the 14 px patch), got {self.fine_stride!r}"
            )
        if not isinstance(self.ncc_polish, bool):
            raise ConfigError(f"refine: ncc_polish must be true or false, got {self.ncc_polish!r}")
        if not isinstance(self.stride_subpatch, bool):
            raise ConfigError(
                f"refine: stride_subpatch must be true or false, got {self.stride_subpatch!r}"
            )
        _choice("local_method", self.local_method, LOCAL_METHODS)
        _integer("local_median", self.local_median, 0, 7)
        if self.local_median > 1 and self.local_median % 2 == 0:
            raise ConfigError(
                f"refine: local_median must be 0, 1 or odd, got {self.local_median!r}"
            )
        _integer("lk_window", self.lk_window, 5, 101)
        if self.lk_window % 2 == 0:
            raise ConfigError(f"refine: lk_window must be odd, got {self.lk_window!r}")
        _integer("lk_levels", self.lk_levels, 0, 6)
        _number("max_fb_error", self.max_fb_error, 0.0, lo_open=True)
        _number("min_ncc", self.min_ncc, -1.0, 1.0)
        _number("min_ncc_margin", self.min_ncc_margin, 0.0, 2.0)
        _choice("keypoints", self.keypoints, GUIDED_KEYPOINTS)
        _number("guide_radius", self.guide_radius, 0.0, lo_open=True)
        _number("ratio", self.ratio, 0.0, 1.0, lo_open=True)
        _number("coarse_ransac", self.coarse_ransac, 0.0, lo_open=True)
        _number("fine_ransac_px", self.fine_ransac_px, 0.0)


# --------------------------------------------------------------------------- result


@dataclass(frozen=True)
class RefineResult:
    """correspondences: the pairs to servo on (the fine ones, or the coarse ones when the
    stage is off, waiting or fell back). coarse: the coarse pairs as given.
    status: "off", "waiting", "refined" or "fallback:<reason>" (see the module).
    coarse_error: median coarse pair displacement in patches (NaN without pairs).
    n_fine: fine pairs that passed the fine stage's own tests (before the random selection).
    timings: seconds per refinement stage, keys "refine_<stage>".
    """

    correspondences: Correspondences
    coarse: Correspondences
    status: str
    coarse_error: float = math.nan
    n_fine: int = 0
    timings: dict = field(default_factory=dict)

    @property
    def refined(self) -> bool:
        return self.status == "refined"


class RefineTally:
    """What the refinement did over one run or trial, for its record: how many steps ended in
    each status ("refined", "waiting", "fallback:<reason>"), the first refined step and the
    status of the last step.

        tally = RefineTally()
        tally.add(step.refine_status)   # once per control step
        record["refine"] = tally.to_dict()
    """

    def __init__(self) -> None:
        self.steps: dict[str, int] = {}
        self.first_refined: int | None = None
        self.last: str | None = None
        self.n = 0

    def add(self, status: str) -> None:
        if status == "refined" and self.first_refined is None:
            self.first_refined = self.n
        self.steps[status] = self.steps.get(status, 0) + 1
        self.last = status
        self.n += 1

    def to_dict(self) -> dict:
        """{steps: {status: count} (sorted), refined_fraction (of the steps; NaN-free: 0.0
        without steps), first_refined (step index or None), last (status or None)}."""
        refined = self.steps.get("refined", 0)
        return {
            "steps": dict(sorted(self.steps.items())),
            "refined_fraction": refined / self.n if self.n else 0.0,
            "first_refined": self.first_refined,
            "last": self.last,
        }


# --------------------------------------------------------------------------- geometry helpers


def patch_size_px(desc: Descriptors) -> np.ndarray:
    """(2,) width and height in image px of one coarse patch (u and v)."""
    h, w = desc.image_size
    return np.array([w, h], np.float64) * desc.patch_size / desc.input_size


def grid_step_px(desc: Descriptors) -> np.ndarray:
    """(2,) image px between neighbouring grid cells along u and v."""
    h, w = desc.image_size
    return np.array([w, h], np.float64) * desc.stride / desc.input_size


def grid_index(desc: Descriptors, px: np.ndarray) -> np.ndarray:
    """(N, 2) int (row, col) of the grid cells whose centres are the pixels px (N, 2) (u, v).

    The inverse of `Descriptors.patch_centers_px`; ShapeError when a pixel is no cell centre
    (the pairs did not come from this grid)."""
    px = np.asarray(px, np.float64).reshape(-1, 2)
    h, w = desc.image_size
    off = (desc.patch_size - 1) / 2.0
    col = ((px[:, 0] + 0.5) * desc.input_size / w - 0.5 - off) / desc.stride
    row = ((px[:, 1] + 0.5) * desc.input_size / h - 0.5 - off) / desc.stride
    rc = np.stack([row, col], axis=1)
    idx = np.rint(rc).astype(np.int64)
    gh, gw = desc.grid
    bad = (np.abs(rc - idx).max(axis=1, initial=0.0) > 1e-3) | (idx[:, 0] < 0) | (idx[:, 1] < 0)
    bad |= (idx[:, 0] >= gh) | (idx[:, 1] >= gw)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ShapeError(
            f"refine: pixel {tuple(px[i])} is not a patch centre of the {gh}x{gw} grid; "
            "the refine stage needs the coarse pairs of these descriptors"
        )
    return idx


def patch_distance(a: np.ndarray, b: np.ndarray, patch_px: np.ndarray) -> np.ndarray:
    """(N,) distance between pixels a and b (N, 2), in patches (per-axis patch sizes)."""
    d = (np.asarray(a, np.float64) - np.asarray(b, np.float64)) / patch_px
    return np.sqrt((d * d).sum(axis=1))


def coarse_error(coarse: Correspondences, patch_px: np.ndarray) -> float:
    """The hand-over's feature error: median |current - desired| of the pairs, in patches."""
    if len(coarse) == 0:
        return math.nan
    return float(np.median(patch_distance(coarse.current_px, coarse.desired_px, patch_px)))


def fit_homography(
    src_px: np.ndarray, dst_px: np.ndarray, threshold_px: float
) -> tuple[np.ndarray | None, np.ndarray]:
    """RANSAC homography (3, 3) mapping src to dst pixels, and the (N,) inlier mask.

    (None, all False) with fewer than 4 pairs or when OpenCV finds none."""
    n = len(src_px)
    if n < 4:
        return None, np.zeros(n, bool)
    H, inl = cv2.findHomography(
        np.asarray(src_px, np.float32),
        np.asarray(dst_px, np.float32),
        cv2.RANSAC,
        float(threshold_px),
        maxIters=2000,
        confidence=0.999,
    )
    if H is None or not np.all(np.isfinite(H)):
        return None, np.zeros(n, bool)
    return H, inl.reshape(-1).astype(bool)


def project(H: np.ndarray, px: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) through homography H (3, 3); points mapped to infinity become NaN."""
    px = np.asarray(px, np.float64).reshape(-1, 2)
    q = np.concatenate([px, np.ones((len(px), 1))], axis=1) @ H.T
    with np.errstate(divide="ignore", invalid="ignore"):
        out = q[:, :2] / q[:, 2:3]
    out[~np.isfinite(out).all(axis=1)] = np.nan
    return out


def normalise_grey(grey: np.ndarray) -> np.ndarray:
    """(H, W) uint8 with the image's mean at 128 and its std at 48 grey levels (clipped), so
    that a global brightness / contrast change between the two views does not bias
    Lucas-Kanade, which assumes constant brightness."""
    g = grey.astype(np.float32)
    std = float(g.std())
    g = (g - float(g.mean())) * (48.0 / max(std, 1e-3)) + 128.0
    return np.clip(g, 0, 255).astype(np.uint8)


def to_grey(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB or (H, W) grey uint8 -> (H, W) grey uint8."""
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ShapeError(
            f"refine: expected an (H, W[, 3]) uint8 image, got {image.dtype} {image.shape}"
        )
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def _select(
    corr: Correspondences, k: int, rng: np.random.Generator, candidates: int
) -> Correspondences:
    """At most k pairs drawn at random (seeded), kept in their original order."""
    n = len(corr)
    if n <= k:
        idx = np.arange(n)
    else:
        idx = np.sort(rng.choice(n, size=k, replace=False))
    return Correspondences(
        corr.desired_px[idx], corr.current_px[idx], corr.similarity[idx], candidates
    )


def _consistent(fine: Correspondences, threshold_px: float) -> tuple[Correspondences, np.ndarray]:
    """The pairs within threshold_px of a RANSAC homography of themselves, and the (N,) mask
    (all pairs when threshold_px is 0 or there are fewer than 5 pairs to test)."""
    n = len(fine)
    if threshold_px <= 0 or n < 5:
        return fine, np.ones(n, bool)
    _, inl = fit_homography(fine.desired_px, fine.current_px, threshold_px)
    out = Correspondences(
        fine.desired_px[inl], fine.current_px[inl], fine.similarity[inl], int(inl.sum())
    )
    return out, inl


# --------------------------------------------------------------------------- subpatch

_OFFSETS = np.array([-1, 0, 1])


def _grid(desc: Descriptors) -> np.ndarray:
    """(Gh, Gw, C) float32 numpy view of the first image's descriptors."""
    return desc.desc[0].detach().cpu().float().numpy()


def _unit(v: np.ndarray) -> np.ndarray:
    """Vectors along the last axis scaled to unit length (zero vectors stay zero)."""
    n = np.sqrt(np.einsum("...c,...c->...", v, v))[..., None]
    return v / np.maximum(n, 1e-12)


def neighbourhood_similarity(
    desired: Descriptors,
    current: Descriptors,
    desired_rc: np.ndarray,
    current_rc: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Cosine similarities around each pair of grid cells (row, col) (N, 2).

    Returns (sim_current, sim_desired), each (N, 3, 3) indexed [dv + 1, du + 1]:
    sim_current[n] = sim(desired cell n, current cells around current cell n) and
    sim_desired[n] = sim(desired cells around desired cell n, current cell n);
    NaN where the neighbour lies outside the grid.
    """
    dg, cg = _grid(desired), _grid(current)

    def around(grid: np.ndarray, rc: np.ndarray, centre_vec: np.ndarray) -> np.ndarray:
        gh, gw = grid.shape[:2]
        r = rc[:, 0, None, None] + _OFFSETS[None, :, None]  # (N, 3, 1)
        c = rc[:, 1, None, None] + _OFFSETS[None, None, :]  # (N, 1, 3)
        r, c = np.broadcast_arrays(r, c)
        inside = (r >= 0) & (r < gh) & (c >= 0) & (c < gw)
        vecs = _unit(grid[np.clip(r, 0, gh - 1), np.clip(c, 0, gw - 1)])  # (N, 3, 3, C)
        s = np.einsum("nabc,nc->nab", vecs, centre_vec).astype(np.float64)
        return np.where(inside, s, np.nan)

    d_vec = _unit(dg[desired_rc[:, 0], desired_rc[:, 1]])  # (N, C)
    c_vec = _unit(cg[current_rc[:, 0], current_rc[:, 1]])
    return around(cg, current_rc, d_vec), around(dg, desired_rc, c_vec)


def subpatch_offsets(sim: np.ndarray, fit: str = "quadratic", temperature: float = 0.02):
    """Sub-cell peak offset (du, dv) (N, 2), in grid cells, of similarities sim (N, 3, 3)
    indexed [dv + 1, du + 1] around a centre cell; each offset is clamped to [-0.5, 0.5]
    (beyond that a neighbour would have been the nearest neighbour).

    "quadratic": the Newton step -H^-1 g of the quadratic through the 9 values (central
    differences; exact for a quadratic peak), per axis where H is not negative definite;
    an axis with a missing (NaN) neighbour or no peak along it gets 0.
    "softargmax": the softmax(sim / temperature)-weighted mean offset (NaN weights 0).
    """
    sim = np.asarray(sim, np.float64)
    if sim.ndim != 3 or sim.shape[1:] != (3, 3):
        raise ShapeError(f"subpatch_offsets: expected (N, 3, 3) similarities, got {sim.shape}")
    if fit == "softargmax":
        z = np.where(np.isfinite(sim), sim / temperature, -np.inf)
        z = z - z.reshape(len(z), -1).max(axis=1)[:, None, None]
        w = np.exp(z)
        w /= w.reshape(len(w), -1).sum(axis=1)[:, None, None]
        du = (w * _OFFSETS[None, None, :]).sum(axis=(1, 2))
        dv = (w * _OFFSETS[None, :, None]).sum(axis=(1, 2))
        out = np.stack([du, dv], axis=1)
    elif fit == "quadratic":
        s0 = sim[:, 1, 1]
        gu = (sim[:, 1, 2] - sim[:, 1, 0]) / 2.0
        gv = (sim[:, 2, 1] - sim[:, 0, 1]) / 2.0
        huu = sim[:, 1, 2] - 2.0 * s0 + sim[:, 1, 0]
        hvv = sim[:, 2, 1] - 2.0 * s0 + sim[:, 0, 1]
        huv = (sim[:, 2, 2] - sim[:, 2, 0] - sim[:, 0, 2] + sim[:, 0, 0]) / 4.0
        det = huu * hvv - huv * huv
        with np.errstate(divide="ignore", invalid="ignore"):
            # 2-D Newton step where the Hessian is negative definite (a true peak)
            full = (huu < 0) & (det > 0)
            du2 = -(hvv * gu - huv * gv) / det
            dv2 = -(huu * gv - huv * gu) / det
            # otherwise per axis (1-D parabola), where that axis has a peak
            du1 = np.where(huu < 0, -gu / huu, 0.0)
            dv1 = np.where(hvv < 0, -gv / hvv, 0.0)
        du = np.where(full, du2, du1)
        dv = np.where(full, dv2, dv1)
        out = np.stack([du, dv], axis=1)
    else:
        raise ConfigError(f"refine: unknown subpatch_fit {fit!r}; expected one of {SUBPATCH_FITS}")
    out[~np.isfinite(out)] = 0.0
    return np.clip(out, -0.5, 0.5)


def refine_subpatch(
    coarse: Correspondences,
    desired: Descriptors,
    current: Descriptors,
    config: RefineConfig,
) -> Correspondences:
    """Sub-patch positions of the coarse pairs (which must come from these two grids).

    side "current": (p, q + offset_q). side "both": the midpoints of (p, q + offset_q) and
    (p + offset_p, q), which correspond exactly where the map between the images is locally
    affine, and average the two fits' errors.
    """
    if len(coarse) == 0:
        return coarse
    d_rc = grid_index(desired, coarse.desired_px)
    c_rc = grid_index(current, coarse.current_px)
    sim_c, sim_d = neighbourhood_similarity(desired, current, d_rc, c_rc)
    fit, tau = config.subpatch_fit, config.softargmax_temperature
    cur = coarse.current_px + subpatch_offsets(sim_c, fit, tau) * grid_step_px(current)
    des = coarse.desired_px
    if config.subpatch_side == "both":
        des_b = coarse.desired_px + subpatch_offsets(sim_d, fit, tau) * grid_step_px(desired)
        des = (des + des_b) / 2.0
        cur = (cur + coarse.current_px) / 2.0
    return Correspondences(des, cur, coarse.similarity.copy(), coarse.candidates)


def refine_stride(
    coarse: Correspondences,
    desired_fine: Descriptors,
    current_fine: Descriptors,
    config: RefineConfig,
) -> tuple[Correspondences, np.ndarray]:
    """Re-match each coarse pair on a finer grid, searching only around the coarse pair.

    desired_fine, current_fine: descriptors at a stride dividing the coarse one, so every
    coarse patch centre is a fine cell centre. For each pair the desired point's fine
    descriptor is compared with the current fine cells within +-max_shift coarse patches of
    the coarse current point; the best one is the new current cell (a best on the window's
    border is no peak: the pair is dropped). With stride_subpatch, the sub-cell peak is then
    fitted as in `refine_subpatch`. Returns (the pairs kept, the (N,) mask of kept pairs).
    """
    n = len(coarse)
    if n == 0:
        return coarse, np.zeros(0, bool)
    d_rc = grid_index(desired_fine, coarse.desired_px)
    c_rc0 = grid_index(current_fine, coarse.current_px)
    ratio = patch_size_px(current_fine) / grid_step_px(current_fine)  # fine cells per patch
    # a peak must be inside the window (its border is no peak), so the window reaches one cell
    # beyond the farthest offset max_shift allows
    r = np.floor(config.max_shift * ratio + 1e-9).astype(int) + 1  # (u, v) cells
    off_v = np.arange(-r[1], r[1] + 1)
    off_u = np.arange(-r[0], r[0] + 1)
    dn, cn = _grid(desired_fine), _grid(current_fine)
    gh, gw = current_fine.grid
    rr = c_rc0[:, 0, None, None] + off_v[None, :, None]
    cc = c_rc0[:, 1, None, None] + off_u[None, None, :]
    rr, cc = np.broadcast_arrays(rr, cc)
    inside = (rr >= 0) & (rr < gh) & (cc >= 0) & (cc < gw)
    vecs = _unit(cn[np.clip(rr, 0, gh - 1), np.clip(cc, 0, gw - 1)])  # (N, 2rv+1, 2ru+1, C)
    sim = np.einsum("nabc,nc->nab", vecs, _unit(dn[d_rc[:, 0], d_rc[:, 1]])).astype(np.float64)
    sim = np.where(inside, sim, -np.inf)
    flat = sim.reshape(n, -1).argmax(axis=1)
    a, b = np.unravel_index(flat, sim.shape[1:])
    ok = (a > 0) & (a < sim.shape[1] - 1) & (b > 0) & (b < sim.shape[2] - 1)
    ok &= np.isfinite(sim[np.arange(n), a, b])
    c_rc = np.stack([c_rc0[:, 0] + off_v[a], c_rc0[:, 1] + off_u[b]], axis=1)
    centres = current_fine.patch_centers_px()
    fine = Correspondences(
        coarse.desired_px[ok].copy(),
        centres[c_rc[ok, 0], c_rc[ok, 1]],
        sim[np.arange(n), a, b][ok],
        int(ok.sum()),
    )
    if config.stride_subpatch:
        fine = refine_subpatch(fine, desired_fine, current_fine, config)
    return fine, ok


# --------------------------------------------------------------------------- local


def refine_local(
    desired_grey: np.ndarray,
    current_grey: np.ndarray,
    coarse: Correspondences,
    patch_px: np.ndarray,
    config: RefineConfig,
) -> tuple[Correspondences, np.ndarray]:
    """Refine each coarse pair's current point photometrically around it.

    Returns (the pairs that passed, with refined current points and, as similarity, the
    NCC score (ncc) or 1 - fb error / max_fb_error (lk); the (N,) bool mask of those pairs).
    Lucas-Kanade runs on globally normalised images (`normalise_grey`); NCC is invariant to
    brightness and contrast by itself. A pair passes when the refinement converged, stayed
    within max_shift patches of the coarse point, and passed its own quality test (lk:
    forward-backward error <= max_fb_error px; ncc: peak correlation >= min_ncc, a peak
    inside the search window).
    """
    n = len(coarse)
    if n == 0:
        return coarse, np.zeros(0, bool)
    d, c = desired_grey, current_grey
    if config.local_median > 1:
        d, c = cv2.medianBlur(d, config.local_median), cv2.medianBlur(c, config.local_median)
    if config.local_method == "lk":
        d, c = normalise_grey(d), normalise_grey(c)
        cur, ok, score = _track_lk(d, c, coarse.desired_px, coarse.current_px, config)
    else:
        cur, ok, score = _track_ncc(d, c, coarse, patch_px, config)
        if config.ncc_polish and ok.any():
            cur[ok] = _polish_lk(
                normalise_grey(d), normalise_grey(c), coarse.desired_px[ok], cur[ok], config
            )
    ok &= np.isfinite(cur).all(axis=1)
    h, w = current_grey.shape
    inside = (cur[:, 0] >= 0) & (cur[:, 0] <= w - 1) & (cur[:, 1] >= 0) & (cur[:, 1] <= h - 1)
    ok &= inside
    ok &= patch_distance(cur, coarse.current_px, patch_px) <= config.max_shift
    out = Correspondences(coarse.desired_px[ok].copy(), cur[ok], score[ok], int(ok.sum()))
    return out, ok


def _track_lk(desired_grey, current_grey, desired_px, current_px, config, levels=None):
    """Forward (desired -> current, from current_px) and backward Lucas-Kanade.
    Returns (current points (N, 2), ok (N,), 1 - fb error / max_fb_error (N,))."""
    desired_grey, current_grey = _same_size(desired_grey, current_grey)
    win = (config.lk_window, config.lk_window)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 0.01)
    p0 = desired_px.astype(np.float32).reshape(-1, 1, 2)
    p1 = current_px.astype(np.float32).reshape(-1, 1, 2).copy()
    levels = config.lk_levels if levels is None else levels
    kw = dict(winSize=win, maxLevel=levels, criteria=crit)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(
        desired_grey, current_grey, p0, p1, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **kw
    )
    back = p0.copy()
    back, st2, _ = cv2.calcOpticalFlowPyrLK(
        current_grey, desired_grey, p1, back, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **kw
    )
    cur = p1.reshape(-1, 2).astype(np.float64)
    fb = np.linalg.norm(back.reshape(-1, 2) - p0.reshape(-1, 2), axis=1).astype(np.float64)
    ok = (st1.reshape(-1) == 1) & (st2.reshape(-1) == 1) & (fb <= config.max_fb_error)
    return cur, ok, 1.0 - fb / config.max_fb_error


def _same_size(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two images padded at the bottom and right (edge pixels repeated) to one size, as
    OpenCV's Lucas-Kanade needs: pixel coordinates are unchanged."""
    if a.shape == b.shape:
        return a, b
    h, w = max(a.shape[0], b.shape[0]), max(a.shape[1], b.shape[1])

    def pad(x):
        return cv2.copyMakeBorder(x, 0, h - x.shape[0], 0, w - x.shape[1], cv2.BORDER_REPLICATE)

    return pad(a), pad(b)


def _polish_lk(desired_grey, current_grey, desired_px, current_px, config):
    """One single-level Lucas-Kanade run from the NCC estimates: its result where it converges
    (forward-backward error <= max_fb_error) within 1 px of the estimate, else the estimate."""
    polished, ok, _ = _track_lk(desired_grey, current_grey, desired_px, current_px, config, 0)
    ok &= np.linalg.norm(polished - current_px, axis=1) <= 1.0
    return np.where(ok[:, None], polished, current_px)


def _track_ncc(desired_grey, current_grey, coarse, patch_px, config):
    # template: one patch (odd sizes); search: +-max_shift patches around the coarse point
    tw, th = (int(2 * (p // 2) + 1) for p in patch_px)
    rw = int(math.ceil(config.max_shift * patch_px[0]))
    rh = int(math.ceil(config.max_shift * patch_px[1]))
    sw, sh = tw + 2 * rw, th + 2 * rh
    d32 = desired_grey.astype(np.float32)
    c32 = current_grey.astype(np.float32)
    n = len(coarse)
    cur = np.full((n, 2), np.nan)
    score = np.full(n, -1.0)
    margin = np.zeros(n)
    ok = np.zeros(n, bool)
    peaks = np.full((n, 3, 3), np.nan)
    for i in range(n):
        tpl = cv2.getRectSubPix(d32, (tw, th), tuple(map(float, coarse.desired_px[i])))
        if float(tpl.std()) < 1e-3:  # flat template: NCC undefined
            continue
        c = coarse.current_px[i]
        win = cv2.getRectSubPix(c32, (sw, sh), (float(c[0]), float(c[1])))
        r = cv2.matchTemplate(win, tpl, cv2.TM_CCOEFF_NORMED)  # (2 rh + 1, 2 rw + 1)
        y, x = np.unravel_index(int(np.argmax(r)), r.shape)
        score[i] = float(r[y, x])
        if not (0 < x < r.shape[1] - 1 and 0 < y < r.shape[0] - 1):
            continue  # peak on the border of the search window: not a peak
        peaks[i] = r[y - 1 : y + 2, x - 1 : x + 2]
        cur[i] = c + np.array([x - rw, y - rh], np.float64)
        # distinct: the best correlation 3 px or more away from the peak is clearly lower
        # (an edge or a repeated pattern correlates almost as well along itself)
        away = r.copy()
        away[max(0, y - 2) : y + 3, max(0, x - 2) : x + 3] = -1.0
        margin[i] = score[i] - float(away.max())
        ok[i] = score[i] >= config.min_ncc and margin[i] >= config.min_ncc_margin
    cur += subpatch_offsets(peaks)  # the sub-pixel peak; 0 where there is none (NaN)
    return cur, ok, score


# --------------------------------------------------------------------------- guided


@dataclass(frozen=True)
class Keypoints:
    """px (M, 2) float64 (u, v); desc (M, D) float32 (SIFT) or uint8 (AKAZE, binary)."""

    px: np.ndarray
    desc: np.ndarray

    def __len__(self) -> int:
        return len(self.px)


class KeypointDetector:
    """SIFT or AKAZE keypoints and descriptors of a grey image (optionally masked)."""

    def __init__(self, method: str = "sift"):
        _choice("keypoints", method, GUIDED_KEYPOINTS)
        self.method = method
        self._det = cv2.SIFT_create() if method == "sift" else cv2.AKAZE_create()

    @property
    def binary(self) -> bool:
        return self.method == "akaze"

    def detect(self, grey: np.ndarray, mask: np.ndarray | None = None) -> Keypoints:
        m = None if mask is None else (np.asarray(mask) > 0).astype(np.uint8) * 255
        kps, desc = self._det.detectAndCompute(grey, m)
        px = np.array([k.pt for k in kps], np.float64).reshape(-1, 2)
        if desc is None or len(kps) == 0:
            width = 61 if self.binary else 128
            desc = np.zeros((0, width), np.uint8 if self.binary else np.float32)
        return Keypoints(px, desc)


def _descriptor_distance(a: np.ndarray, b: np.ndarray, binary: bool) -> np.ndarray:
    """Row-wise distances (K,) between descriptors a, b (K, D): L2 or Hamming."""
    if binary:
        return np.unpackbits(np.bitwise_xor(a, b), axis=1).sum(axis=1).astype(np.float64)
    d = a.astype(np.float32) - b.astype(np.float32)
    return np.sqrt(np.einsum("ij,ij->i", d, d)).astype(np.float64)


def guided_match(
    desired: Keypoints,
    current: Keypoints,
    predicted_px: np.ndarray,
    radius_px: np.ndarray,
    ratio: float,
    binary: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Match keypoints only within an ellipse around their predicted current positions.

    predicted_px: (Md, 2) predicted current pixel of every desired keypoint (NaN: none).
    radius_px: (2,) semi-axes (u, v) of the search ellipse in px.
    A pair (i, j) is kept when j is the nearest descriptor among the current keypoints inside
    i's ellipse, passes the ratio test against the second nearest there (a lone candidate
    passes), and i is also j's nearest among the desired keypoints whose ellipse holds j.
    Returns (desired index (P,), current index (P,), descriptor distance (P,)).
    """
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    if len(desired) == 0 or len(current) == 0:
        return empty
    # spatial candidates: pairs (i, j) with j inside i's ellipse
    from scipy.spatial import cKDTree

    has_pred = np.flatnonzero(np.isfinite(predicted_px).all(axis=1))
    if len(has_pred) == 0:
        return empty
    # in coordinates scaled by the semi-axes the ellipse is the unit circle
    tree_d = cKDTree(predicted_px[has_pred] / radius_px)
    tree_c = cKDTree(current.px / radius_px)
    pairs = tree_d.sparse_distance_matrix(tree_c, 1.0, output_type="ndarray")
    if len(pairs) == 0:
        return empty
    ii, jj = has_pred[pairs["i"].astype(np.int64)], pairs["j"].astype(np.int64)
    dist = _descriptor_distance(desired.desc[ii], current.desc[jj], binary)
    # best and second best per desired keypoint
    order = np.lexsort((dist, ii))
    ii, jj, dist = ii[order], jj[order], dist[order]
    first = np.ones(len(ii), bool)
    first[1:] = ii[1:] != ii[:-1]
    second = np.zeros(len(ii), bool)
    second[1:] = first[:-1] & ~first[1:]  # the entry right after a first of the same i
    best_i, best_j, best_d = ii[first], jj[first], dist[first]
    second_d = np.full(len(desired), np.inf)
    second_d[ii[second]] = dist[second]
    passes = best_d < ratio * second_d[best_i]
    passes |= ~np.isfinite(second_d[best_i])  # a lone candidate
    # mutual: i must be the nearest desired keypoint of j among the candidates of j
    order_j = np.lexsort((dist, jj))
    first_j = np.ones(len(jj), bool)
    first_j[1:] = jj[order_j][1:] != jj[order_j][:-1]
    nearest_of_j = np.full(len(current), -1)
    nearest_of_j[jj[order_j][first_j]] = ii[order_j][first_j]
    passes &= nearest_of_j[best_j] == best_i
    return best_i[passes], best_j[passes], best_d[passes]


# --------------------------------------------------------------------------- stride


def with_stride(extractor: DenseExtractor, stride: int) -> DenseExtractor:
    """An extractor with the same backbone (weights shared) and binning at another stride."""
    b = extractor.backbone
    if b.stride == stride:
        return extractor
    if b.name == "dense-sift":
        from .features.dense_sift import DenseSiftBackbone

        nb = DenseSiftBackbone(b.input_size, b.patch_size, stride)
    elif b.name.startswith("dinov2"):
        from .features.dinov2 import check_stride

        nb = copy.copy(b)  # shares the model; forward() reads the stride
        nb.stride = check_stride(stride, b.patch_size)
    else:
        raise ConfigError(f"refine: cannot change the stride of backbone {b.name!r}")
    return DenseExtractor(nb, extractor.beta)


# --------------------------------------------------------------------------- the stage


class Refiner:
    """The refinement stage with what it caches of the desired view.

    desired_rgb: (H, W, 3) uint8 (or (H, W) grey for local / guided).
    desired: the coarse Descriptors of the desired view (their grid defines the patch size
        every distance is measured in; subpatch reads them).
    desired_mask: optional (H, W) foreground mask of the desired view (guided keypoints).
    extractor: the coarse DenseExtractor; stride mode builds its finer twin from it.

        refiner = Refiner(RefineConfig(mode="local"), desired_rgb, desired_desc)
        res = refiner.refine(rgb, coarse, current_desc)   # res.correspondences, res.status
    """

    def __init__(
        self,
        config: RefineConfig,
        desired_rgb: np.ndarray,
        desired: Descriptors,
        desired_mask: np.ndarray | None = None,
        extractor: DenseExtractor | None = None,
    ):
        if not isinstance(config, RefineConfig):
            raise ConfigError(f"refine: expected a RefineConfig, got {type(config).__name__}")
        self.config = config
        self.desired = desired
        self.patch_px = patch_size_px(desired)
        self.desired_mask = desired_mask
        self._desired_rgb = desired_rgb
        self._desired_grey = None
        self._keypoints = None
        self._desired_keys = None
        self._fine = None
        self._desired_fine = None
        if config.mode == "stride":
            if extractor is None:
                raise ConfigError("refine: mode stride needs the dense extractor")
            coarse_stride = extractor.backbone.stride
            if config.fine_stride >= coarse_stride or coarse_stride % config.fine_stride:
                raise ConfigError(
                    f"refine: fine_stride {config.fine_stride} must divide the coarse stride "
                    f"{coarse_stride} and be smaller (every coarse patch centre must be a "
                    "fine one)"
                )
            self._fine = with_stride(extractor, config.fine_stride)
        if config.mode in ("local", "guided"):
            self._desired_grey = to_grey(desired_rgb)
            if self._desired_grey.shape != tuple(desired.image_size):
                raise ShapeError(
                    f"refine: desired image {self._desired_grey.shape} does not match the "
                    f"descriptors' image size {tuple(desired.image_size)}"
                )
        if config.mode == "guided":
            self._keypoints = KeypointDetector(config.keypoints)
            self._desired_keys = self._keypoints.detect(self._desired_grey, desired_mask)

    def refine(
        self,
        current_rgb: np.ndarray,
        coarse: Correspondences,
        current: Descriptors | None = None,
        current_mask: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
    ) -> RefineResult:
        """The pairs to servo on for one current image and its coarse pairs.

        current: the current coarse Descriptors (subpatch needs them).
        rng: generator for the selection of num_pairs fine pairs (default: seeded with 0).
        """
        cfg = self.config
        err = coarse_error(coarse, self.patch_px)
        if cfg.mode == "none":
            return RefineResult(coarse, coarse, "off", err)
        if len(coarse) < 4:
            return RefineResult(coarse, coarse, "fallback:too_few_coarse", err)
        if cfg.engage_below is not None and not err <= cfg.engage_below:
            return RefineResult(coarse, coarse, "waiting", err)
        rng = np.random.default_rng(0) if rng is None else rng
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        reason = None
        prediction = coarse.current_px  # where each fine point is expected, per pair
        if cfg.mode == "subpatch":
            if current is None:
                raise ConfigError("refine: mode subpatch needs the current descriptors")
            fine = refine_subpatch(coarse, self.desired, current, cfg)
            timings["refine_fit"] = time.perf_counter() - t0
        elif cfg.mode == "local":
            grey = to_grey(current_rgb)
            timings["refine_grey"] = time.perf_counter() - t0
            t1 = time.perf_counter()
            fine, ok = refine_local(self._desired_grey, grey, coarse, self.patch_px, cfg)
            prediction = coarse.current_px[ok]
            fine, inl = _consistent(fine, cfg.fine_ransac_px)
            prediction = prediction[inl]
            timings["refine_track"] = time.perf_counter() - t1
        elif cfg.mode == "stride":
            fine, ok = self._stride(current_rgb, coarse, timings)
            prediction = coarse.current_px[ok]
        else:
            H, inl = fit_homography(
                coarse.desired_px,
                coarse.current_px,
                cfg.coarse_ransac * float(self.patch_px.mean()),
            )
            timings["refine_homography"] = time.perf_counter() - t0
            if H is None or int(inl.sum()) < cfg.min_pairs:
                return RefineResult(coarse, coarse, "fallback:no_homography", err, 0, timings)
            fine = self._guided(current_rgb, H, current_mask, timings)
            prediction = project(H, fine.desired_px)
        n_fine = len(fine)
        if n_fine < cfg.min_pairs:
            reason = "too_few_pairs"
        elif float(np.median(patch_distance(fine.current_px, prediction, self.patch_px))) > (
            cfg.max_disagreement
        ):
            reason = "disagree"
        if reason is not None:
            return RefineResult(coarse, coarse, f"fallback:{reason}", err, n_fine, timings)
        k = cfg.num_pairs or len(coarse)
        out = _select(fine, k, rng, n_fine)
        return RefineResult(out, coarse, "refined", err, n_fine, timings)

    def _guided(self, current_rgb, H, current_mask, timings) -> Correspondences:
        cfg = self.config
        t0 = time.perf_counter()
        grey = to_grey(current_rgb)
        cur = self._keypoints.detect(grey, current_mask)
        t1 = time.perf_counter()
        des = self._desired_keys
        pred = project(H, des.px)
        i, j, dist = guided_match(
            des, cur, pred, cfg.guide_radius * self.patch_px, cfg.ratio, self._keypoints.binary
        )
        scale = 512.0 if not self._keypoints.binary else 8.0 * des.desc.shape[1]
        fine = Correspondences(des.px[i], cur.px[j], 1.0 - dist / scale, len(i))
        fine, _ = _consistent(fine, cfg.fine_ransac_px)
        timings["refine_detect"] = t1 - t0
        timings["refine_match"] = time.perf_counter() - t1
        return fine

    def _stride(self, current_rgb, coarse, timings) -> tuple[Correspondences, np.ndarray]:
        t0 = time.perf_counter()
        if self._desired_fine is None:  # described once, on the first engaged call
            self._desired_fine = self._fine.describe([self._desired_rgb])
            timings["refine_desired"] = time.perf_counter() - t0
            t0 = time.perf_counter()
        cur = self._fine.describe([current_rgb])
        t1 = time.perf_counter()
        out, ok = refine_stride(coarse, self._desired_fine, cur, self.config)
        timings["refine_backbone"] = t1 - t0
        timings["refine_matching"] = time.perf_counter() - t1
        return out, ok

import json
import math

import cv2
import numpy as np
import pytest
import torch
from conftest import make_pair

from vitvs_cli import textures
from vitvs_cli.errors import ConfigError, ShapeError
from vitvs_cli.features import DenseExtractor
from vitvs_cli.features.base import Descriptors
from vitvs_cli.matching import Correspondences, MatchConfig, match_descriptors
from vitvs_cli.refine import (
    Keypoints,
    RefineConfig,
    Refiner,
    fit_homography,
    grid_index,
    grid_step_px,
    guided_match,
    patch_size_px,
    refine_local,
    refine_stride,
    refine_subpatch,
    subpatch_offsets,
    to_grey,
    with_stride,
)

# ----------------------------------------------------------------------- sub-patch fit


def _peak(delta, hessian=((-0.2, 0.05), (0.05, -0.3)), top=0.9):
    """(1, 3, 3) samples [dv + 1, du + 1] of a quadratic peak at delta = (du, dv)."""
    Hm = np.array(hessian)
    out = np.empty((1, 3, 3))
    for a, dv in enumerate((-1, 0, 1)):
        for b, du in enumerate((-1, 0, 1)):
            x = np.array([du, dv]) - np.array(delta)
            out[0, a, b] = top + 0.5 * x @ Hm @ x
    return out


@pytest.mark.parametrize("delta", [(0.3, -0.2), (-0.45, 0.1), (0.0, 0.0), (0.12, 0.37)])
def test_quadratic_fit_recovers_a_peak_between_patches(delta):
    np.testing.assert_allclose(subpatch_offsets(_peak(delta))[0], delta, atol=1e-9)


def test_quadratic_fit_clamps_and_ignores_missing_neighbours():
    far = subpatch_offsets(_peak((0.9, -0.8)))[0]  # beyond half a cell: clamped
    np.testing.assert_allclose(far, (0.5, -0.5))
    s = _peak((0.3, -0.2))
    s[0, :, 2] = np.nan  # right column outside the grid: no fit along u, v still fitted
    du, dv = subpatch_offsets(s)[0]
    assert du == 0.0 and abs(dv + 0.2) < 0.1


def test_softargmax_moves_towards_the_peak():
    iso = ((-0.2, 0.0), (0.0, -0.2))
    off = subpatch_offsets(_peak((0.3, -0.2), hessian=iso), "softargmax", 0.02)[0]
    assert 0.05 < off[0] <= 0.3 and -0.2 <= off[1] < -0.02  # towards the peak, shrunk
    centred = subpatch_offsets(_peak((0.0, 0.0), hessian=((-0.2, 0), (0, -0.2))), "softargmax")
    np.testing.assert_allclose(centred[0], 0.0, atol=1e-12)


def _encoding_desc(gh, gw, shift=(0.0, 0.0), omega=0.3, stride=14):
    """Descriptors whose cosine similarity is (cos w du + cos w dv) / 2 for cells whose
    positions differ by (du, dv) cells; this grid's cell (r, c) sits at (c + su, r + sv)."""
    r, c = np.meshgrid(np.arange(gh), np.arange(gw), indexing="ij")
    u, v = (c + shift[0]) * omega, (r + shift[1]) * omega
    d = np.stack([np.cos(u), np.sin(u), np.cos(v), np.sin(v)], axis=-1) / np.sqrt(2.0)
    size = 14 + (gh - 1) * stride
    t = torch.tensor(d, dtype=torch.float32)[None]
    return Descriptors(t, (size, size), size, 14, stride)


@pytest.mark.parametrize("side", ["current", "both"])
def test_subpatch_recovers_the_shift_of_a_synthetic_grid(side):
    s = np.array([0.3, -0.2])  # current cell (r, c) shows the desired position (c, r) + s
    D = _encoding_desc(12, 12)
    C = _encoding_desc(12, 12, tuple(s))
    rc = np.array([[r, c] for r in range(3, 9, 2) for c in range(2, 10, 3)])
    d_px = D.patch_centers_px()[rc[:, 0], rc[:, 1]]
    coarse = Correspondences(d_px, d_px.copy(), np.ones(len(rc)), len(rc))  # shift rounds to 0
    fine = refine_subpatch(coarse, D, C, RefineConfig(mode="subpatch", subpatch_side=side))
    step = grid_step_px(C)
    # desired px p corresponds to current px p - s * step; tan(w s) / (2 tan(w / 2)) ~ s
    err = fine.current_px - (fine.desired_px - s * step)
    assert np.abs(err).max() < 0.01 * step.max()
    coarse_err = np.abs(coarse.current_px - (coarse.desired_px - s * step)).max()
    assert coarse_err > 0.2 * step.max()


def test_grid_index_inverts_patch_centres_and_rejects_other_pixels(dense_sift, pair):
    D = DenseExtractor(dense_sift, 0).describe([pair[0]])
    centres = D.patch_centers_px()
    rc = np.array([[0, 0], [3, 7], [21, 21]])
    np.testing.assert_array_equal(grid_index(D, centres[rc[:, 0], rc[:, 1]]), rc)
    with pytest.raises(ShapeError, match="not a patch centre"):
        grid_index(D, centres[3, 7][None] + 2.0)


def test_stride_search_recovers_the_shift_on_a_fine_grid():
    s = np.array([-0.35, 0.25])  # in coarse cells (14 px); 0.7 / 0.5 cells of the fine grid
    D14, D7 = _encoding_desc(10, 10), _encoding_desc(19, 19, stride=7, omega=0.15)
    C7 = _encoding_desc(19, 19, tuple(2 * s), stride=7, omega=0.15)
    rc = np.array([[r, c] for r in range(2, 8, 2) for c in range(2, 8, 2)])
    d_px = D14.patch_centers_px()[rc[:, 0], rc[:, 1]]
    coarse = Correspondences(d_px, d_px.copy(), np.ones(len(rc)), len(rc))
    fine, ok = refine_stride(coarse, D7, C7, RefineConfig(mode="stride"))
    assert ok.all()
    err = fine.current_px - (fine.desired_px - s * 14)
    assert np.abs(err).max() < 0.15


@pytest.mark.parametrize("s_u, found", [(-0.9, True), (0.95, True), (-1.4, False)])
def test_stride_search_reaches_max_shift_and_no_farther(s_u, found):
    # max_shift 1 patch = 2 cells of the stride-7 grid: 0.9 patch (1.8 cells) is found,
    # 1.4 patches (2.8 cells) is beyond the search and dropped
    D7 = _encoding_desc(19, 19, stride=7, omega=0.15)
    C7 = _encoding_desc(19, 19, (2 * s_u, 0.0), stride=7, omega=0.15)
    d_px = _encoding_desc(10, 10).patch_centers_px()[[4, 5], [4, 5]]
    coarse = Correspondences(d_px, d_px.copy(), np.ones(2), 2)
    fine, ok = refine_stride(coarse, D7, C7, RefineConfig(mode="stride", max_shift=1.0))
    assert ok.all() == found and ok.any() == found
    if found:
        err = fine.current_px[:, 0] - (fine.desired_px[:, 0] - s_u * 14)
        assert np.abs(err).max() < 0.3, err


# ----------------------------------------------------------------------- local


def _shifted(shift, size=(240, 320), seed=3):
    h, w = size
    d = cv2.resize(textures.poster(seed), (w, h), interpolation=cv2.INTER_AREA)
    M = np.array([[1.0, 0.0, shift[0]], [0.0, 1.0, shift[1]]])
    return d, cv2.warpAffine(d, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


@pytest.mark.parametrize("method", ["lk", "ncc"])
def test_local_recovers_a_subpixel_translation(method):
    shift = np.array([5.37, -3.61])
    d, c = _shifted(shift)
    u, v = np.meshgrid(np.arange(40.0, 281.0, 20.0), np.arange(40.0, 201.0, 20.0))
    d_px = np.stack([u.ravel(), v.ravel()], axis=1)
    # the coarse pairs: same pixel (the shift is below half a patch), one planted 3 patches off
    c_px = d_px.copy()
    c_px[7] += (45.0, 0.0)
    coarse = Correspondences(d_px, c_px, np.ones(len(d_px)), len(d_px))
    patch = np.array([14.0 * 320 / 308, 14.0 * 240 / 308])
    cfg = RefineConfig(mode="local", local_method=method, local_median=0)
    fine, ok = refine_local(to_grey(d), to_grey(c), coarse, patch, cfg)
    assert not ok[7]  # its true position is outside the search window: dropped
    assert ok.sum() >= 0.9 * len(ok)
    err = np.linalg.norm(fine.current_px - fine.desired_px - shift, axis=1)
    assert np.median(err) < 0.1, np.median(err)
    est = np.median(fine.current_px - fine.desired_px, axis=0)
    np.testing.assert_allclose(est, shift, atol=0.1)


@pytest.mark.parametrize("method", ["lk", "ncc"])
def test_local_refines_between_images_of_two_sizes(method):
    """A current image cropped smaller than the desired one (vitvs match on any pair): the
    shift is recovered as on equal sizes (OpenCV's Lucas-Kanade wants one size)."""
    shift = np.array([2.3, -1.6])
    d, c = _shifted(shift)
    c = c[:200, :260]
    u, v = np.meshgrid(np.arange(40.0, 221.0, 20.0), np.arange(40.0, 161.0, 20.0))
    d_px = np.stack([u.ravel(), v.ravel()], axis=1)
    coarse = Correspondences(d_px, d_px.copy(), np.ones(len(d_px)), len(d_px))
    patch = np.array([14.0 * 320 / 308, 14.0 * 240 / 308])
    cfg = RefineConfig(mode="local", local_method=method, local_median=0)
    fine, ok = refine_local(to_grey(d), to_grey(c), coarse, patch, cfg)
    assert ok.mean() > 0.8
    est = np.median(fine.current_px - fine.desired_px, axis=0)
    np.testing.assert_allclose(est, shift, atol=0.1)


def test_ncc_margin_rejects_a_repeated_pattern():
    # a pattern repeating every 7 px both ways: the template correlates as well one period
    # away, so the margin test drops every pair; the textured poster passes
    h, w = 240, 320
    yy, xx = np.mgrid[0:h, 0:w]
    wave = np.sin(xx * 2 * np.pi / 7.0) + np.sin(yy * 2 * np.pi / 7.0)
    stripes = (127 + 60 * wave).astype(np.uint8)
    u, v = np.meshgrid(np.arange(40.0, 281.0, 40.0), np.arange(40.0, 201.0, 40.0))
    d_px = np.stack([u.ravel(), v.ravel()], axis=1)
    coarse = Correspondences(d_px, d_px + (1.0, 0.0), np.ones(len(d_px)), len(d_px))
    patch = np.array([14.0 * 320 / 308, 14.0 * 240 / 308])
    cfg = RefineConfig(mode="local", local_method="ncc", local_median=0)
    _, ok = refine_local(stripes, stripes, coarse, patch, cfg)
    assert not ok.any()
    _, ok = refine_local(stripes, stripes, coarse, patch, cfg.replace(min_ncc_margin=0.0))
    assert ok.mean() > 0.5  # the peaks themselves are perfect: the margin rejects them
    d, c = _shifted(np.array([1.0, 0.0]))
    _, ok = refine_local(to_grey(d), to_grey(c), coarse, patch, cfg)
    assert ok.mean() > 0.8


def test_lk_forward_backward_test_rejects_what_it_cannot_track():
    # the current view is another texture: LK still "converges" somewhere, but tracking back
    # does not return to the start, so the forward-backward test drops the pairs
    d, _ = _shifted(np.array([0.0, 0.0]))
    other = cv2.resize(textures.poster(11), (320, 240), interpolation=cv2.INTER_AREA)
    u, v = np.meshgrid(np.arange(40.0, 281.0, 40.0), np.arange(40.0, 201.0, 40.0))
    d_px = np.stack([u.ravel(), v.ravel()], axis=1)
    coarse = Correspondences(d_px, d_px.copy(), np.ones(len(d_px)), len(d_px))
    patch = np.array([14.0 * 320 / 308, 14.0 * 240 / 308])
    cfg = RefineConfig(mode="local", local_method="lk", local_median=0)
    _, ok = refine_local(to_grey(d), to_grey(other), coarse, patch, cfg)
    assert ok.mean() < 0.2
    _, ok_same = refine_local(
        to_grey(d), to_grey(_shifted(np.array([1.3, -0.7]))[1]), coarse, patch, cfg
    )
    assert ok_same.mean() > 0.8
    # some unrelated pairs pass every other test (converged, within max_shift): with the
    # forward-backward test switched off (a huge allowed error) they would be kept
    loose = cfg.replace(max_fb_error=1e3)
    _, ok_loose = refine_local(to_grey(d), to_grey(other), coarse, patch, loose)
    assert ok_loose.any() and not ok[ok_loose].any()


def test_local_survives_a_brightness_and_contrast_change():
    shift = np.array([-2.4, 1.7])
    d, c = _shifted(shift)
    c = np.clip(c.astype(np.float32) * 0.7 + 30.0, 0, 255).astype(np.uint8)
    u, v = np.meshgrid(np.arange(40.0, 281.0, 40.0), np.arange(40.0, 201.0, 40.0))
    d_px = np.stack([u.ravel(), v.ravel()], axis=1)
    coarse = Correspondences(d_px, d_px.copy(), np.ones(len(d_px)), len(d_px))
    patch = np.array([14.0 * 320 / 308, 14.0 * 240 / 308])
    for method in ("lk", "ncc"):
        cfg = RefineConfig(mode="local", local_method=method)
        fine, ok = refine_local(to_grey(d), to_grey(c), coarse, patch, cfg)
        assert ok.mean() > 0.8, method
        est = np.median(fine.current_px - fine.desired_px, axis=0)
        np.testing.assert_allclose(est, shift, atol=0.2, err_msg=method)


# ----------------------------------------------------------------------- guided


def _noisy_coarse(d_px, H, patch_px, rng):
    """Coarse pairs at the truth plus up to +-0.45 patch of grid quantisation."""
    true = textures.project_homography(H, d_px)
    return true + rng.uniform(-0.45, 0.45, true.shape) * patch_px


def test_guided_rejects_a_planted_outlier_and_a_copied_region(dense_sift):
    d, c, H = make_pair(0, 8.0)
    rng = np.random.default_rng(1)
    D = DenseExtractor(dense_sift, 1).describe([d])
    patch = patch_size_px(D)
    # the copied region: a 70 x 70 block of the current image pasted 150 px to the right
    c = c.copy()
    c[200:270, 400:470] = c[200:270, 250:320]
    u, v = np.meshgrid(np.linspace(80, 560, 6), np.linspace(80, 400, 4))
    d_px = np.stack([u.ravel(), v.ravel()], axis=1)
    c_px = _noisy_coarse(d_px, H, patch, rng)
    c_px[5] = (600.0, 40.0)  # a planted outlier among the coarse pairs
    coarse = Correspondences(d_px, c_px, np.ones(len(d_px)), len(d_px))
    cfg = RefineConfig(mode="guided", num_pairs=200)
    # the coarse homography leaves the planted pair out of its inliers
    _, inl = fit_homography(d_px, c_px, cfg.coarse_ransac * float(patch.mean()))
    assert not inl[5] and inl.sum() >= 20
    res = Refiner(cfg, d, D).refine(c, coarse)
    assert res.status == "refined"
    fine = res.correspondences
    assert len(fine) >= 40
    err = np.linalg.norm(fine.current_px - textures.project_homography(H, fine.desired_px), axis=1)
    # within the 2 px of the final consistency check; a copied or planted pair is >= 150 px off
    assert np.median(err) < 0.5 and err.max() < 2.5, err
    x, y = fine.current_px[:, 0], fine.current_px[:, 1]
    rows = (y >= 200) & (y < 270)
    in_source, in_copy = rows & (x >= 250) & (x < 320), rows & (x >= 400) & (x < 470)
    # the source block's content is in the current image twice: its keypoints are matched (at
    # the source, by err above), and no pair lands on the copy, whose own desired content is
    # gone (a check that selects pairs, unlike one over the empty set)
    assert in_source.sum() >= 3 and not in_copy.any(), (in_source.sum(), in_copy.sum())
    assert set(res.timings) == {"refine_homography", "refine_detect", "refine_match"}


def test_guided_match_keeps_only_candidates_inside_the_radius():
    desc = np.eye(4, dtype=np.float32)
    des = Keypoints(np.array([[10.0, 10.0], [50.0, 50.0]]), desc[:2])
    # current: kp 0 is the right one for desired 0, kp 1 an identical descriptor far away
    cur = Keypoints(np.array([[12.0, 11.0], [90.0, 10.0], [51.0, 50.0]]), desc[[0, 0, 1]])
    pred = np.array([[11.0, 10.0], [50.0, 50.0]])
    i, j, _ = guided_match(des, cur, pred, np.array([5.0, 5.0]), 0.8)
    assert list(zip(i.tolist(), j.tolist(), strict=True)) == [(0, 0), (1, 2)]
    # a prediction that sends desired 0 next to the far copy matches that one instead
    pred[0] = (88.0, 10.0)
    i, j, _ = guided_match(des, cur, pred, np.array([5.0, 5.0]), 0.8)
    assert (0, 1) in list(zip(i.tolist(), j.tolist(), strict=True))


# ----------------------------------------------------------------------- hand-over


@pytest.fixture(scope="module")
def translated(dense_sift):
    """Desired, current (the desired texture moved by 0.4 patch), descriptors, truth."""
    h, w = 480, 640
    shift = np.array([0.4 * 14 * w / 308, -0.3 * 14 * h / 308])
    d = cv2.resize(textures.poster(5), (w, h), interpolation=cv2.INTER_AREA)
    M = np.array([[1.0, 0.0, shift[0]], [0.0, 1.0, shift[1]]])
    c = cv2.warpAffine(d, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    ex = DenseExtractor(dense_sift, 1)
    D, C = ex.describe([d]), ex.describe([c])
    coarse = match_descriptors(D, C, MatchConfig(24), np.random.default_rng(0))
    return d, c, D, C, ex, coarse, shift


def _err(corr, shift):
    return np.linalg.norm(corr.current_px - corr.desired_px - shift, axis=1)


@pytest.mark.parametrize(
    "cfg, bound_px",
    [
        (RefineConfig(mode="subpatch"), None),  # half a cell at most: 0.3 x the coarse error
        (RefineConfig(mode="stride"), 1.0),
        (RefineConfig(mode="local"), 0.3),
        (RefineConfig(mode="local", local_method="lk"), 0.3),
        (RefineConfig(mode="guided"), 0.5),
        (RefineConfig(mode="guided", keypoints="akaze"), 0.5),
    ],
    ids=["subpatch", "stride", "local-ncc", "local-lk", "guided-sift", "guided-akaze"],
)
def test_every_mode_refines_the_dense_sift_pairs(translated, cfg, bound_px):
    d, c, D, C, ex, coarse, shift = translated
    res = Refiner(cfg, d, D, extractor=ex).refine(c, coarse, C, rng=np.random.default_rng(0))
    assert res.status == "refined", res.status
    assert len(res.correspondences) >= cfg.min_pairs
    assert all(k.startswith("refine_") for k in res.timings) and res.timings
    coarse_med = np.median(_err(coarse, shift))
    fine_med = np.median(_err(res.correspondences, shift))
    assert coarse_med > 5.0  # the coarse pairs are off by about 0.4 patch
    assert fine_med < 0.3 * coarse_med, (fine_med, coarse_med)
    if bound_px is not None:  # the photometric and keypoint modes reach sub-pixel pairs
        assert fine_med < bound_px, fine_med


def test_mode_none_and_waiting_return_the_coarse_pairs(translated):
    d, c, D, C, ex, coarse, _ = translated
    off = Refiner(RefineConfig(), d, D).refine(c, coarse, C)
    assert off.status == "off" and off.correspondences is coarse and not off.refined
    # a shift under half a patch leaves the best buddies on the same cells: coarse error 0
    res = Refiner(RefineConfig(mode="local", engage_below=0.5), d, D).refine(c, coarse, C)
    assert res.coarse_error == 0.0 and res.refined
    # pairs 2 patches apart are waited for when refinement engages below 1 patch
    far = Correspondences(
        coarse.desired_px, coarse.current_px + 2 * patch_size_px(D), coarse.similarity
    )
    res = Refiner(RefineConfig(mode="local", engage_below=1.0), d, D).refine(c, far, C)
    assert res.coarse_error == pytest.approx(2 * math.sqrt(2))
    assert res.status == "waiting" and res.correspondences is far


@pytest.mark.parametrize("mode", ["local", "guided", "stride"])
def test_fall_back_to_coarse_when_refinement_loses_the_pairs(translated, mode):
    d, c, D, C, ex, coarse, _ = translated
    flat = np.full_like(c, 128)  # the fine stage finds nothing in a featureless image
    cfg = RefineConfig(mode=mode)
    res = Refiner(cfg, d, D, extractor=ex).refine(flat, coarse, C)
    assert res.status == "fallback:too_few_pairs", res.status
    assert res.n_fine < cfg.min_pairs
    assert res.correspondences is coarse and not res.refined


def test_guided_falls_back_when_the_coarse_pairs_agree_on_no_plane(translated):
    d, c, D, C, ex, coarse, _ = translated
    rng = np.random.default_rng(5)
    h, w = d.shape[:2]
    cfg = RefineConfig(mode="guided")  # min_pairs 8 coarse inliers for its homography
    for consistent, status in ((6, "fallback:no_homography"), (12, "refined")):
        cur = coarse.current_px.copy()
        cur[consistent:] = rng.uniform([0, 0], [w, h], (len(cur) - consistent, 2))
        mixed = Correspondences(coarse.desired_px, cur, coarse.similarity, len(cur))
        res = Refiner(cfg, d, D).refine(c, mixed, C)
        assert res.status == status, (consistent, res.status)


def test_fall_back_when_fine_and_coarse_disagree(translated):
    d, c, D, C, ex, coarse, _ = translated
    # the true shift is 0.5 patch from the coarse points: a 0.1-patch agreement rule trips
    cfg = RefineConfig(mode="local", max_disagreement=0.1)
    res = Refiner(cfg, d, D).refine(c, coarse, C)
    assert res.status == "fallback:disagree" and res.correspondences is coarse


def test_too_few_coarse_pairs_fall_back(translated):
    d, c, D, C, ex, coarse, _ = translated
    few = Correspondences(coarse.desired_px[:3], coarse.current_px[:3], coarse.similarity[:3])
    res = Refiner(RefineConfig(mode="local"), d, D).refine(c, few, C)
    assert res.status == "fallback:too_few_coarse" and res.correspondences is few


def test_selection_is_seeded(translated):
    d, c, D, C, ex, coarse, _ = translated
    r = Refiner(RefineConfig(mode="guided", num_pairs=10), d, D)
    a = r.refine(c, coarse, rng=np.random.default_rng(3)).correspondences
    b = r.refine(c, coarse, rng=np.random.default_rng(3)).correspondences
    assert len(a) == 10
    np.testing.assert_array_equal(a.current_px, b.current_px)
    others = [r.refine(c, coarse, rng=np.random.default_rng(s)).correspondences for s in (4, 5)]
    assert any(not np.array_equal(o.current_px, a.current_px) for o in others)  # drawn
    every = r.config.replace(num_pairs=1000)
    pool = Refiner(every, d, D).refine(c, coarse).correspondences
    assert len(pool) > 10
    pool_rows = {tuple(p) for p in np.hstack([pool.desired_px, pool.current_px])}
    assert {tuple(p) for p in np.hstack([a.desired_px, a.current_px])} <= pool_rows


def test_with_stride_builds_the_fine_twin(dense_sift):
    ex = DenseExtractor(dense_sift, 1)
    fine = with_stride(ex, 7)
    assert fine.backbone.stride == 7 and fine.beta == 1 and ex.backbone.stride == 14
    assert with_stride(ex, 14) is ex


def test_subpatch_and_stride_need_their_inputs(translated):
    d, c, D, C, ex, coarse, _ = translated
    with pytest.raises(ConfigError, match="needs the current descriptors"):
        Refiner(RefineConfig(mode="subpatch"), d, D).refine(c, coarse)
    with pytest.raises(ConfigError, match="needs the dense extractor"):
        Refiner(RefineConfig(mode="stride"), d, D)
    # on a stride-7 coarse grid, stride 2 would put coarse centres between fine cells and 7
    # would describe the same grid again
    coarse7 = with_stride(ex, 7)
    for fine_stride in (2, 7):
        cfg = RefineConfig(mode="stride", fine_stride=fine_stride)
        with pytest.raises(ConfigError, match="must divide the coarse stride 7 and be smaller"):
            Refiner(cfg, d, D, extractor=coarse7)


# ----------------------------------------------------------------------- configuration


@pytest.mark.parametrize(
    "key,value,match",
    [
        ("mode", "fine", "unknown mode 'fine'"),
        ("engage_below", 0.0, "engage_below must be a number > 0"),
        ("engage_below", "x", "engage_below must be a number"),
        ("min_pairs", 2, "min_pairs must be an integer >= 3"),
        ("min_pairs", 8.0, "min_pairs must be an integer"),
        ("max_shift", -1.0, "max_shift must be a number > 0"),
        ("max_disagreement", math.nan, "max_disagreement must be a number"),
        ("num_pairs", -1, "num_pairs must be an integer >= 0"),
        ("subpatch_fit", "cubic", "unknown subpatch_fit"),
        ("subpatch_side", "desired", "unknown subpatch_side"),
        ("softargmax_temperature", 0.0, "softargmax_temperature must be a number > 0"),
        ("softargmax_temperature", 11.0, "softargmax_temperature must be a number > 0 and <= 10"),
        ("min_pairs", True, "min_pairs must be an integer"),
        ("max_shift", True, "max_shift must be a number"),
        ("fine_stride", 14, "fine_stride must be one of 1, 2, 7"),
        ("fine_stride", True, "fine_stride must be one of"),
        ("stride_subpatch", 1, "stride_subpatch must be true or false"),
        ("local_method", "sad", "unknown local_method"),
        ("local_median", 4, "local_median must be 0, 1 or odd"),
        ("local_median", 9, "local_median must be an integer 0..7"),
        ("ncc_polish", "yes", "ncc_polish must be true or false"),
        ("lk_window", 20, "lk_window must be odd"),
        ("lk_window", 3, "lk_window must be an integer 5..101"),
        ("lk_levels", 7, "lk_levels must be an integer 0..6"),
        ("max_fb_error", 0, "max_fb_error must be a number > 0"),
        ("min_ncc", 1.5, "min_ncc must be a number >= -1 and <= 1"),
        ("min_ncc_margin", -0.1, "min_ncc_margin must be a number >= 0"),
        ("keypoints", "orb", "unknown keypoints 'orb'"),
        ("guide_radius", 0, "guide_radius must be a number > 0"),
        ("ratio", 1.2, "ratio must be a number > 0 and <= 1"),
        ("coarse_ransac", -2, "coarse_ransac must be a number > 0"),
        ("fine_ransac_px", -1, "fine_ransac_px must be a number >= 0"),
    ],
)
def test_bad_config_values_give_one_line_errors(key, value, match):
    with pytest.raises(ConfigError, match=match) as info:
        RefineConfig.from_dict({"mode": "local", key: value})
    assert "\n" not in str(info.value) and str(info.value).startswith("refine: ")


def test_unknown_config_key_is_an_error():
    with pytest.raises(ConfigError, match="refine: unknown option"):
        RefineConfig.from_dict({"mode": "local", "radius": 2})
    cfg = RefineConfig.from_dict(RefineConfig(mode="guided", ratio=0.7).to_dict())
    assert cfg == RefineConfig(mode="guided", ratio=0.7)
    json.dumps(RefineConfig().to_dict(), allow_nan=False)  # run logs are strict JSON


# ----------------------------------------------------------------------- CLI (issue 11)
def _cli(argv, capsys):
    from vitvs_cli.cli import main

    with pytest.raises(SystemExit) as e:
        main(argv)
    out = capsys.readouterr()
    return e.value.code, out.out, out.err


def test_match_reports_the_refine_status_and_the_gain_on_the_builtin_pair(tmp_path, capsys):
    docs = {}
    for mode in ("none", "local"):
        argv = ["match", "--backbone", "dense-sift", "--refine", mode]
        argv += ["-o", str(tmp_path / f"{mode}.npz"), "--json", str(tmp_path / f"{mode}.json")]
        code, out, err = _cli(argv, capsys)
        assert code == 0, err
        docs[mode] = json.loads((tmp_path / f"{mode}.json").read_text())
        assert "median error" in out and "within one patch" in out
    none, local = docs["none"], docs["local"]
    assert none["refine"]["status"] == "off" and "ground_truth_coarse" not in none
    assert local["refine"]["status"] == "refined" and "refine local: refined" in out
    n, c = len(local["current_px"]), local["refine"]["coarse_pairs"]
    assert f"{n} pairs (refined from {c} coarse pairs of {none['candidates']} candidates)" in out
    # the coarse pairs of the refined run are the unrefined run's pairs (same seed)
    assert local["ground_truth_coarse"] == none["ground_truth"]
    assert local["ground_truth"]["median_px"] < 0.5 * none["ground_truth"]["median_px"]
    g = local["ground_truth"]
    assert g["within_one_patch_pairs"] == g["pairs"] == len(local["current_px"])
    assert "refine_track" in local["time_ms"]
    z = np.load(tmp_path / "local.npz")
    assert z["coarse_current_px"].shape == (24, 2)


@pytest.mark.parametrize(
    "extra,needle",
    [
        (["--refine", "fancy"], "unknown mode 'fancy'"),
        (["--refine", "local", "--refine-option", "engage_below"], "KEY=VALUE"),
        (["--refine", "local", "--refine-option", "colour=red"], "unknown option(s) colour"),
        (["--refine", "local", "--refine-option", "min_pairs=two"], "min_pairs must be"),
        (["--refine", "local", "--refine-option", "max_shift=NaN"], "must be finite"),
        (["--refine", "local", "--refine-option", "mode=guided"], "--refine MODE"),
    ],
)
def test_match_bad_refine_options_give_one_line_errors(tmp_path, capsys, extra, needle):
    argv = ["match", "--backbone", "dense-sift", "-o", str(tmp_path / "m.npz"), *extra]
    code, _, err = _cli(argv, capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("vitvs: error: "), err
    assert needle in lines[0], err
    assert not (tmp_path / "m.npz").exists()


@pytest.mark.parametrize("command", ["servo-sim", "grasp-sim"])
def test_sim_commands_refuse_bad_refine_and_rotation_score(tmp_path, capsys, command):
    for extra, needle in (
        (["--refine", "fancy"], "unknown mode 'fancy'"),
        (["--rotation-score", "votes"], "unknown rotation score 'votes'"),
        (["--backbone", "orb", "--refine", "local"], "needs a dense backbone"),
    ):
        argv = [command, *extra, "--out", str(tmp_path / "run"), "--no-progress"]
        if "--backbone" not in extra:
            argv += ["--backbone", "dense-sift"]
        code, _, err = _cli(argv, capsys)
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and needle in lines[0], (extra, err)
        assert not (tmp_path / "run").exists()


def test_refine_tally_counts_statuses_and_the_first_refined_step():
    from vitvs_cli.refine import RefineTally

    t = RefineTally()
    assert t.to_dict() == {
        "steps": {},
        "refined_fraction": 0.0,
        "first_refined": None,
        "last": None,
    }
    for s in ("waiting", "waiting", "refined", "fallback:disagree", "refined"):
        t.add(s)
    d = t.to_dict()
    assert d["steps"] == {"fallback:disagree": 1, "refined": 2, "waiting": 2}
    assert d["refined_fraction"] == pytest.approx(0.4)
    assert d["first_refined"] == 2 and d["last"] == "refined"

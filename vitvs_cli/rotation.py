"""Initial rotation compensation: which in-plane rotation of the current image fits best?

The current image is rotated by each candidate angle (default 0, 90, 180, -90 degrees; any N
equally spaced angles on request), each rotation is matched against the desired view by a
`CandidateMatcher` (dense best buddies or a sparse baseline: the same loop for both), and one
score, chosen by name, ranks the candidates:

    paper      mean similarity of K pairs drawn as the controller draws them (dense: K random
               best buddies; sparse: the K closest matches), K = 48 while scoring, as in the
               authors' benchmark (`find_and_set_best_pose` of catkin_ws/ibvs/src/vitvs_v2.py
               raises num_pairs to 48 for the four trial poses and restores it afterwards).
               Best buddies exist at every angle, so these four means lie close together.
    buddies    the share of ALL pairs (best buddies, or cross-checked sparse matches) among the
               desired patches/keypoints: a wrong turn leaves fewer exact best buddies.
    geometric  the share of all pairs consistent with ONE similarity transform (RANSAC, OpenCV
               estimateAffinePartial2D, deterministic) whose rotation is within half the
               candidate spacing of 0 (45 deg for 4 angles): pairs of a wrong quarter turn are
               scattered, or (rotation-invariant features such as ORB) consistent only with a
               transform that undoes the wrong turn, and neither counts.

Margin rule: when the best two candidates are within `margin` (relative: (best - second) /
best), `fallback_angles` (8) equally spaced angles are scored and the result carries
`recheck=True`, telling a simulator to check the roll again once the feature error stops falling.

No decision: when no candidate has `min_pairs` pairs and a positive score, or the best two still
tie exactly after the fallback (e.g. an all-black or uniform image), the result has
`decided=False`, `angle_deg=0.0` (no roll) and a `status` saying why. This is a typed result,
not an exception, because a featureless or lost view is a normal state in a batch of trials
(the simulators record it and carry on); `RotationResult.require()` raises
`RotationUndecidedError` (a `VitvsError`) for callers that must not go on without a decision.

Sign convention: `angle_deg` is the counter-clockwise rotation (as displayed, v pointing down)
to apply to the current image so that it looks like the desired one. Rotating the camera by
+angle_deg about its optical axis (+z of the OpenCV camera frame) has the same effect on the
image, so a robot compensates by that roll.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from .config import check_integer, check_number, finite_or_none, is_finite_number
from .errors import ConfigError, VitvsError
from .features import DenseExtractor
from .features.base import Descriptors
from .matching import Correspondences, MatchConfig, match_descriptors

SCORES = ("paper", "buddies", "geometric")
#: K while scoring with `paper`, as the authors' benchmark does.
PAPER_SCORING_PAIRS = 48
#: Relative margin below which the fallback angles are tried, per score. `paper` keeps the
#: paper's behaviour (only an exact tie triggers the fallback); its margins are a few thousandths.
DEFAULT_MARGIN = {"paper": 0.0, "buddies": 0.15, "geometric": 0.25}


#: Quarter turns within the image's size (True) or swapped (False), per score, as measured by
#: commands/bench_rotation.py (dense-sift, first 200 poses, unperturbed; wrong turns kept /
#: swapped): paper 74 / 103 (built-in poster), 19 / 27 (coffee photo); buddies 16 / 13 and
#: 8 / 3; geometric 23 / 14 and 10 / 8. The paper's mean similarity suffers from the stretch
#: of a swapped quarter turn; the counting scores suffer more from the cropped ends.
DEFAULT_KEEP_SIZE = {"paper": True, "buddies": False, "geometric": False}


class RotationUndecidedError(VitvsError):
    """Rotation compensation could not tell the candidate angles apart."""


@dataclass(frozen=True)
class RotationConfig:
    """How candidates are scored and decided.

    score: one of SCORES. angles: number of equally spaced first candidates.
    scoring_pairs: K of the `paper` score. margin: relative margin of the margin rule (None: the
    score's DEFAULT_MARGIN; 0: only exact ties). fallback_angles: angles tried when it fires
    (0 disables the fallback). min_pairs: fewer pairs make a candidate invalid.
    min_inliers, min_inlier_ratio: `geometric` needs this many inliers, and this share of the
    candidate's pairs (chance gives about 5-10 of 150 pairs). A ratio of 0.25 turned 2 wrong
    decisions of 120 poses (dense-sift, built-in poster) into no decision, but 9 right ones
    too, so it is off by default.
    ransac_threshold: inlier distance of `geometric` as a fraction of the larger image side.
    ransac: "bounded" (scale-bounded two-point RANSAC) or "opencv" (see fit_similarity).
    keep_size: rotate quarter turns within the image's own size instead of swapping width
    and height (see rotate_candidates); None: the score's DEFAULT_KEEP_SIZE.
    seed: seeds the `paper` selection (every angle gets the same seed).
    fine: after the decision, estimate the roll the winning candidate leaves (up to half the
    spacing, 45 deg for quarter turns) from a similarity fitted to its pairs by RANSAC
    (fit_similarity, inlier distance fine_threshold of the larger image side, min_inliers
    inliers), and keep it only when the view rolled by it scores higher (fine_roll; up to
    fine_steps fits). RotationResult.fine, roll_deg = angle_deg + the kept residual. An
    extension beyond the paper, off by default.
    """

    score: str = "paper"
    angles: int = 4
    scoring_pairs: int = PAPER_SCORING_PAIRS
    margin: float | None = None
    fallback_angles: int = 8
    min_pairs: int = 4
    min_inliers: int = 12
    min_inlier_ratio: float = 0.0
    ransac_threshold: float = 0.04
    ransac: str = "bounded"
    keep_size: bool | None = None
    seed: int = 0
    fine: bool = False
    fine_threshold: float = 0.02
    fine_steps: int = 2
    fine_search: tuple[float, ...] = (15.0, 30.0)

    def __post_init__(self) -> None:
        if self.score not in SCORES:
            raise ConfigError(
                f"unknown rotation score {self.score!r}; expected one of {', '.join(SCORES)}"
            )
        candidate_angles(self.angles)
        if self.fallback_angles != 0:
            candidate_angles(self.fallback_angles)
        for name in ("scoring_pairs", "min_pairs", "min_inliers", "fine_steps"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"rotation {name} must be a positive integer, got {v!r}")
        if self.margin is not None and not (
            is_finite_number(self.margin) and 0.0 <= self.margin < 1.0
        ):
            raise ConfigError(f"rotation margin must be in [0, 1), got {self.margin!r}")
        if self.ransac not in RANSAC_METHODS:
            raise ConfigError(
                f"unknown RANSAC method {self.ransac!r}; expected one of {RANSAC_METHODS}"
            )
        if not (is_finite_number(self.min_inlier_ratio) and 0.0 <= self.min_inlier_ratio <= 1.0):
            raise ConfigError(
                f"rotation min_inlier_ratio must be in [0, 1], got {self.min_inlier_ratio!r}"
            )
        for name in ("ransac_threshold", "fine_threshold"):
            v = getattr(self, name)
            if not (is_finite_number(v) and 0.0 < v < 1.0):
                raise ConfigError(f"rotation {name} must be in (0, 1), got {getattr(self, name)!r}")

    @property
    def margin_threshold(self) -> float:
        return DEFAULT_MARGIN[self.score] if self.margin is None else float(self.margin)

    @property
    def keep_quarter_turn_size(self) -> bool:
        return DEFAULT_KEEP_SIZE[self.score] if self.keep_size is None else bool(self.keep_size)


@dataclass(frozen=True)
class CandidateScore:
    """One candidate angle: its score, pairs (all of them), and for `geometric` the fit.

    margin: score minus the best score of the other candidates (> 0 only for a clear winner).
    inliers: pairs consistent with the fitted similarity (None until fitted);
    fit_angle_deg, fit_scale: that similarity (current -> desired pixels), i.e. the residual
    rotation this candidate leaves (None when no fit).
    """

    angle_deg: float
    score: float
    pairs: int
    margin: float = float("nan")
    inliers: int | None = None
    fit_angle_deg: float | None = None
    fit_scale: float | None = None

    def to_dict(self) -> dict:
        return {
            "score": finite_or_none(self.score),
            "pairs": self.pairs,
            "margin": finite_or_none(self.margin),
            "inliers": self.inliers,
            "fit_angle_deg": finite_or_none(self.fit_angle_deg),
            "fit_scale": finite_or_none(self.fit_scale),
        }


@dataclass(frozen=True)
class RotationResult:
    """angle_deg: best angle (0.0 when undecided); scores: {angle_deg: score} of every angle
    tried; matches: {angle_deg: all pairs of that rotation}.

    score: the score's name; candidates: {angle_deg: CandidateScore}; margin: the winner's
    relative margin (best - second) / best (1 when no other candidate scored); recheck: the
    margin rule fired (check again later); decided: False when the candidates could not be
    told apart (see `status`).
    fine: the fine roll (RotationConfig.fine, see fine_roll): {"residual_deg", "kept",
    "steps", "score"}, or None when not asked for; roll_deg: the roll to apply, angle_deg plus
    the kept residual.
    """

    angle_deg: float
    scores: dict[float, float]
    matches: dict[float, Correspondences]
    score: str = "paper"
    candidates: dict[float, CandidateScore] = field(default_factory=dict)
    margin: float = float("nan")
    recheck: bool = False
    decided: bool = True
    status: str = "ok"
    fine: dict | None = None

    @property
    def roll_deg(self) -> float:
        """The roll to apply: angle_deg, plus the fine roll's residual where it was kept."""
        if self.fine is not None and self.fine["kept"]:
            return float(self.angle_deg + self.fine["residual_deg"])
        return float(self.angle_deg)

    @property
    def pairs(self) -> dict[float, int]:
        return {a: len(m) for a, m in self.matches.items()}

    def require(self) -> RotationResult:
        """self, or RotationUndecidedError when there was no decision."""
        if not self.decided:
            raise RotationUndecidedError(f"rotation compensation: {self.status}")
        return self

    def to_dict(self) -> dict:
        """JSON-safe summary (no NaN or Infinity: non-finite numbers become null)."""
        return {
            "angle_deg": self.angle_deg,
            "decided": self.decided,
            "status": self.status,
            "score": self.score,
            "margin": finite_or_none(self.margin),
            "recheck": self.recheck,
            "scores": {f"{a:g}": finite_or_none(s) for a, s in self.scores.items()},
            "pairs": {f"{a:g}": n for a, n in self.pairs.items()},
            "candidates": {f"{a:g}": c.to_dict() for a, c in self.candidates.items()},
            # only with the fine roll asked for: records without it stay as they were
            **({"fine": self.fine, "roll_deg": self.roll_deg} if self.fine is not None else {}),
        }


def candidate_angles(n: int = 4) -> list[float]:
    """N equally spaced angles in (-180, 180], starting at 0: 4 -> [0, 90, 180, -90].

    At least 2: a single candidate has nothing to be compared with (no margin, no choice)."""
    if not isinstance(n, int) or isinstance(n, bool) or n < 2:
        raise ConfigError(
            f"number of rotation angles must be an integer of at least 2 (one angle leaves "
            f"nothing to choose), got {n!r}"
        )
    out = []
    for i in range(n):
        a = 360.0 * i / n
        out.append(a - 360.0 if a > 180.0 else a)
    return out


def rotate_image(
    image: np.ndarray, angle_deg: float, border: int = 0, keep_size: bool = False
) -> np.ndarray:
    """Rotate counter-clockwise (as displayed) about the image centre.

    Multiples of 90 degrees are exact (np.rot90; width and height swap for 90 and -90) unless
    keep_size; other angles (and every angle with keep_size) keep the size and fill what is
    uncovered with `border`, as a camera rolled about its optical axis would see the scene
    (minus what comes into view). Colour and grey images are interpolated bilinearly, bool
    masks by nearest neighbour.
    """
    q = angle_deg / 90.0
    if abs(q - round(q)) < 1e-9 and (not keep_size or round(q) % 2 == 0 or _square(image)):
        return np.ascontiguousarray(np.rot90(image, k=int(round(q)) % 4))
    h, w = image.shape[:2]
    M = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), angle_deg, 1.0)
    interp = cv2.INTER_NEAREST if image.dtype == bool else cv2.INTER_LINEAR  # masks: nearest
    src = image.astype(np.uint8) if image.dtype == bool else image
    out = cv2.warpAffine(src, M, (w, h), flags=interp, borderValue=border)
    return out.astype(bool) if image.dtype == bool else out


def _square(image: np.ndarray) -> bool:
    return image.shape[0] == image.shape[1]


# matchers ---------------------------------------------------------------------------------
@runtime_checkable
class CandidateMatcher(Protocol):
    """Matches rotations of the current image against the cached desired view.

    selection: how the controller picks its K pairs from all of them: "random" (dense best
    buddies, the paper) or "best" (sparse: the K closest, pairs sorted best first).
    population: the number of desired patches / keypoints the shares of `buddies` and
    `geometric` are relative to; a candidate's pairs may carry their own in
    extra["population"] (DenseCandidates, SparseCandidates: the smaller of the desired and the
    rotated current view's usable patches / keypoints, so grey corners do not count).
    """

    selection: str
    population: int

    def match_angles(
        self,
        current: np.ndarray,
        angles: Sequence[float],
        current_mask: np.ndarray | None,
        keep_size: bool = True,
    ) -> dict[float, Correspondences]:
        """{angle: all pairs between the desired view and `current` rotated by angle
        (rotate_candidates)}; current_px are pixels of the rotated image."""
        ...


def rotate_candidates(current, angles, current_mask=None, keep_size: bool = True):
    """[(rotated image, mask or None)] per angle; what is uncovered is grey 128.

    The mask is the rotated current_mask AND the pixels the rotation covers (None when the
    rotation covers everything and there is no current_mask), so the grey corners neither
    match nor count against a candidate.

    keep_size (default): quarter turns of a non-square image keep its size (and lose the ends
    of its long side) instead of swapping width and height: the network input is square, and
    a swapped image would reach it stretched by (W/H)^2 against the desired view (1.78 at
    640 x 480); a camera roll, as in the authors' benchmark, does not stretch either.
    """
    ones = np.ones(current.shape[:2], bool)
    out = []
    for a in angles:
        im = rotate_image(current, a, border=128, keep_size=keep_size)
        cover = rotate_image(ones, a, keep_size=keep_size)
        m = None
        if current_mask is not None:
            m = rotate_image(np.asarray(current_mask) > 0, a, keep_size=keep_size)
        if not cover.all():
            m = cover if m is None else (m & cover)
        out.append((im, m))
    return out


def _with_population(m: Correspondences, n: int) -> Correspondences:
    return replace(m, extra={**m.extra, "population": max(int(n), 1)})


class DenseCandidates:
    """Best-buddy matching of a dense extractor; all rotations go through it in one batch."""

    selection = "random"

    def __init__(
        self,
        extractor: DenseExtractor,
        desired: Descriptors,
        cutoff: float = 1.0,
        desired_mask: np.ndarray | None = None,
    ):
        self.extractor, self.desired, self.desired_mask = extractor, desired, desired_mask
        gm = desired.grid_mask(desired_mask)
        n = int(np.prod(desired.grid))
        self.population = n if gm is None else int(np.count_nonzero(gm))
        self._all = MatchConfig(num_pairs=max(n, 1), cutoff=cutoff)  # K = every patch: all

    def match_angles(self, current, angles, current_mask=None, keep_size=True):
        rot = rotate_candidates(current, angles, current_mask, keep_size)
        # Without keep_size quarter turns swap width and height; all are resized to the S x S
        # input anyway, so resize here and describe every rotation in one batch.
        size = self.extractor.backbone.input_size
        square = [cv2.resize(im, (size, size), interpolation=cv2.INTER_AREA) for im, _ in rot]
        batch = self.extractor.describe(square)
        out = {}
        for i, (a, (im, m)) in enumerate(zip(angles, rot, strict=True)):
            d = _with_size(batch[i], im.shape[:2])
            rng = np.random.default_rng(0)  # unused: K covers every candidate
            pairs = match_descriptors(self.desired, d, self._all, rng, self.desired_mask, m)
            gm = d.grid_mask(m)
            valid = int(np.prod(d.grid)) if gm is None else int(np.count_nonzero(gm))
            out[a] = _with_population(pairs, min(self.population, valid))
        return out


class SparseCandidates:
    """Cross-checked matching of a sparse baseline (SparseMatcher) against cached features."""

    selection = "best"

    def __init__(self, matcher, desired_features):
        """matcher: features.sparse.SparseMatcher; desired_features: its detect() output."""
        self.desired = desired_features
        self.population = max(len(desired_features[0]), 1)
        self._matcher = copy.copy(matcher)  # shares the detector; keeps every match
        self._matcher.num_pairs = 2**31 - 1

    def match_angles(self, current, angles, current_mask=None, keep_size=True):
        out = {}
        rot = rotate_candidates(current, angles, current_mask, keep_size)
        for a, (im, m) in zip(angles, rot, strict=True):
            feats = self._matcher.detect(im, m)
            pairs = self._matcher.match_features(self.desired, feats)
            out[a] = _with_population(pairs, min(self.population, len(feats[0])))
        return out


# scores -----------------------------------------------------------------------------------
def paper_score(
    pairs: Correspondences, k: int = PAPER_SCORING_PAIRS, selection: str = "random", seed: int = 0
) -> float:
    """Mean similarity of K pairs picked as the controller picks them (-inf without pairs).

    "random": K drawn without replacement by default_rng(seed) from the pairs in their order,
    the very draw match_descriptors makes with num_pairs = K; "best": the first K.
    """
    n = len(pairs)
    if n == 0:
        return float("-inf")
    k = min(k, n)
    if selection == "best":
        idx = np.arange(k)
    else:
        idx = np.sort(np.random.default_rng(seed).choice(n, size=k, replace=False))
    return float(np.mean(pairs.similarity[idx]))


#: Scales a similarity fit may have (current -> desired pixels): the start views of the poster
#: benchmark are 0.75 to 1.6 times the desired distance away (tilt widens that locally); fits
#: far outside collapse all current points onto a cluster of desired points (measured with
#: opencv's unbounded fit on perturbed ORB views: scale 0.02).
FIT_SCALES = (0.4, 2.5)
RANSAC_METHODS = ("bounded", "opencv")


def fit_similarity(
    pairs: Correspondences,
    threshold_px: float,
    method: str = "bounded",
    seed: int = 0,
    iterations: int = 1000,
    scales: tuple[float, float] = FIT_SCALES,
) -> tuple[int, float | None, float | None]:
    """(inliers, rotation deg, scale) of the similarity current_px -> desired_px by RANSAC.

    rotation: counter-clockwise as displayed (the further rotation the current image needs).
    "bounded": two-point hypotheses drawn by default_rng(seed), only those with a scale in
    `scales` are counted, the best is refined by least squares on its inliers.
    "opencv": cv2.estimateAffinePartial2D (RANSAC, OpenCV's RNG re-seeded, so repeatable);
    it cannot bound the scale, so a fit outside `scales` counts as no fit.
    (0, None, None) below 2 pairs or without an admissible fit.
    """
    if method not in RANSAC_METHODS:
        raise ConfigError(f"unknown RANSAC method {method!r}; expected one of {RANSAC_METHODS}")
    n = len(pairs)
    if n < 2:
        return 0, None, None
    a = pairs.current_px[:, 0] + 1j * pairs.current_px[:, 1]
    b = pairs.desired_px[:, 0] + 1j * pairs.desired_px[:, 1]
    if method == "opencv":
        cv2.setRNGSeed(int(seed))
        M, inl = cv2.estimateAffinePartial2D(
            pairs.current_px.astype(np.float32),
            pairs.desired_px.astype(np.float32),
            method=cv2.RANSAC,
            ransacReprojThreshold=float(threshold_px),
            maxIters=2000,
            confidence=0.999,
            refineIters=10,
        )
        if M is None or inl is None:
            return 0, None, None
        z = complex(M[0, 0], M[1, 0])
        if not scales[0] <= abs(z) <= scales[1]:
            return 0, None, None
        return int(np.count_nonzero(inl)), -math.degrees(math.atan2(z.imag, z.real)), abs(z)
    rng = np.random.default_rng(seed)
    i = rng.integers(0, n, iterations)
    j = rng.integers(0, n, iterations)
    da = a[i] - a[j]
    ok = np.abs(da) > 2.0 * threshold_px  # well-separated samples only
    if not ok.any():
        return 0, None, None
    z = (b[i][ok] - b[j][ok]) / da[ok]  # (M,) rotation and scale, in image axes
    t = b[i][ok] - z * a[i][ok]
    ok2 = (np.abs(z) >= scales[0]) & (np.abs(z) <= scales[1])
    if not ok2.any():
        return 0, None, None
    z, t = z[ok2], t[ok2]
    inl = np.abs(z[:, None] * a[None, :] + t[:, None] - b[None, :]) < threshold_px  # (M, N)
    best = int(np.argmax(inl.sum(1)))  # first maximum: deterministic
    zb, mask = z[best], inl[best]
    if mask.sum() >= 2:  # least-squares refinement on the inliers, kept if admissible
        am, bm = a[mask] - a[mask].mean(), b[mask] - b[mask].mean()
        zr = np.vdot(am, bm) / max(np.vdot(am, am).real, 1e-12)
        tr = b[mask].mean() - zr * a[mask].mean()
        mr = np.abs(zr * a + tr - b) < threshold_px
        if scales[0] <= abs(zr) <= scales[1] and mr.sum() >= mask.sum():
            zb, mask = zr, mr
    # In image axes (v down) the angle of z is clockwise as displayed: negate it.
    return int(mask.sum()), -math.degrees(math.atan2(zb.imag, zb.real)), float(abs(zb))


def _threshold_px(pairs: Correspondences, fraction: float) -> float:
    if len(pairs) == 0:
        return 1.0
    side = max(np.ptp(pairs.desired_px, axis=0).max(), np.ptp(pairs.current_px, axis=0).max())
    return max(fraction * float(side), 1.0)


def score_candidates(
    matches: dict[float, Correspondences],
    config: RotationConfig,
    selection: str = "random",
    population: int = 1,
    spacing_deg: float = 90.0,
    fits: dict[float, tuple] | None = None,
) -> dict[float, CandidateScore]:
    """Score every candidate's pairs with config.score (invalid candidates: -inf), margins
    included. `fits` caches geometric fits between calls ({angle: fit_similarity(...)})."""
    raw = {}
    for a, m in matches.items():
        pop = max(int(m.extra.get("population", population)), 1)
        inl = fa = fs = None
        if len(m) < config.min_pairs:
            s = float("-inf")
        elif config.score == "paper":
            s = paper_score(m, config.scoring_pairs, selection, config.seed)
        elif config.score == "buddies":
            s = len(m) / pop
        else:
            if fits is not None and a in fits:
                inl, fa, fs = fits[a]
            else:
                thr = _threshold_px(m, config.ransac_threshold)
                inl, fa, fs = fit_similarity(m, thr, config.ransac, config.seed)
                if fits is not None:
                    fits[a] = (inl, fa, fs)
            ok = fa is not None and abs(fa) <= spacing_deg / 2.0 + 1e-9
            ok = ok and inl >= max(config.min_inliers, config.min_inlier_ratio * len(m))
            s = inl / pop if ok else float("-inf")
        raw[a] = (s, len(m), inl, fa, fs)
    out = {}
    for a, (s, n, inl, fa, fs) in raw.items():
        others = [v[0] for b, v in raw.items() if b != a]
        best_other = max(others) if others else float("-inf")
        margin = s - best_other if math.isfinite(s) else float("-inf")
        out[a] = CandidateScore(a, s, n, margin, inl, fa, fs)
    return out


def _rank(cands: dict[float, CandidateScore]) -> tuple[float | None, float, float]:
    """(best angle or None, best score, relative margin). Ties go to the first angle; the
    margin is 1 when no other candidate has a score (as against a rival scoring 0)."""
    order = sorted(cands, key=lambda a: -cands[a].score)  # stable: first listed wins ties
    best = order[0]
    s1 = cands[best].score
    if not math.isfinite(s1) or s1 <= 0:
        return None, s1, float("nan")
    s2 = cands[order[1]].score if len(order) > 1 else float("-inf")
    rel = 1.0 if not math.isfinite(s2) else (s1 - s2) / abs(s1)
    return best, s1, rel


def compensate_rotation(
    matcher: CandidateMatcher | DenseExtractor,
    current: np.ndarray | Descriptors,
    *legacy,
    angles: Sequence[float] | None = None,
    config: RotationConfig | None = None,
    current_mask: np.ndarray | None = None,
    **legacy_kw,
) -> RotationResult:
    """The rotation of `current` that best fits the desired view of `matcher`.

    compensate_rotation(matcher, current_image, config=RotationConfig(...), current_mask=m)
    works for every CandidateMatcher (DenseCandidates, SparseCandidates). `angles` overrides
    the first candidates (default candidate_angles(config.angles)).

    The older dense form compensate_rotation(extractor, desired, current_rgb, angles,
    match_config, seed, desired_mask, current_mask) still works (score `paper`, K = 48,
    cutoff from match_config).
    """
    if isinstance(matcher, DenseExtractor):
        kw = {"angles": angles} if angles is not None else {}
        if current_mask is not None:
            kw["current_mask"] = current_mask
        return _legacy_dense(matcher, current, *legacy, **kw, **legacy_kw)
    if legacy or legacy_kw:
        raise ConfigError(
            "compensate_rotation(matcher, current, ...): pass only angles, config and "
            f"current_mask, by keyword (got {len(legacy)} more positional, {sorted(legacy_kw)})"
        )
    config = RotationConfig() if config is None else config
    angles = candidate_angles(config.angles) if angles is None else [float(a) for a in angles]
    if len(angles) < 2:
        raise ConfigError(
            f"compensate_rotation: at least 2 candidate angles are needed, got {angles}"
        )
    sel, pop = matcher.selection, matcher.population
    fits: dict[float, tuple] = {}
    keep = config.keep_quarter_turn_size
    matches = dict(matcher.match_angles(current, angles, current_mask, keep))
    spacing = 360.0 / len(angles)
    cands = score_candidates(matches, config, sel, pop, spacing, fits)
    best, _, rel = _rank(cands)
    recheck = False
    if best is None:
        return _undecided(config, matches, cands, "no candidate has enough pairs and a score > 0")
    thr = config.margin_threshold
    if rel <= thr and config.fallback_angles > len(angles):
        recheck = True
        more = [a for a in candidate_angles(config.fallback_angles) if a not in matches]
        if more:
            matches.update(matcher.match_angles(current, more, current_mask, keep))
        spacing = 360.0 / config.fallback_angles
        cands = score_candidates(matches, config, sel, pop, spacing, fits)
        best, _, rel = _rank(cands)
        if best is None:
            return _undecided(config, matches, cands, "no fallback angle has a score > 0")
    if rel <= 0.0:
        tied = [f"{a:g}" for a, c in cands.items() if c.score == cands[best].score]
        return _undecided(config, matches, cands, f"angles {', '.join(tied)} deg tie exactly")
    scores = {a: c.score for a, c in cands.items()}
    fine = None
    if config.fine:
        fine = fine_roll(matcher, current, best, matches[best], config, spacing, current_mask, keep)
    return RotationResult(
        float(best), scores, matches, config.score, cands, rel, recheck, fine=fine
    )


def fit_residual(pairs: Correspondences, config: RotationConfig, spacing_deg: float):
    """(inliers, angle deg or None): the similarity fitted to `pairs` (RotationConfig.fine),
    its angle None unless it has config.min_inliers inliers and stays within half the
    spacing."""
    thr = _threshold_px(pairs, config.fine_threshold)
    inliers, angle, _ = fit_similarity(pairs, thr, config.ransac, config.seed)
    ok = angle is not None and inliers >= config.min_inliers
    return int(inliers), (angle if ok and abs(angle) <= spacing_deg / 2.0 + 1e-9 else None)


def fine_roll(
    matcher: CandidateMatcher,
    current,
    angle: float,
    pairs: Correspondences,
    config: RotationConfig,
    spacing_deg: float,
    current_mask=None,
    keep_size: bool = True,
) -> dict:
    """The roll the winning candidate `angle` leaves (RotationConfig.fine).

    Fit a similarity to its pairs, match the view rolled by the fitted residual, and keep the
    residual only when that view scores higher (the decision's paper score: mean similarity
    of K pairs); then fit again from the kept view's pairs, up to config.fine_steps fits. When
    the first fit finds no better view (symmetric content or wrong pairs dominate it), the
    views at the offsets config.fine_search (both signs) are scored and the best, if better,
    is kept and fitted from. Nothing better than the quarter turn: residual 0, not kept.
    Returns {"residual_deg" (the kept total), "kept", "score" (the quarter turn's), "steps":
    [{"how" (fit / search), "offset_deg", "score", "kept", and for fits "fit_deg",
    "inliers", "pairs"}]}."""
    k, sel, half = config.scoring_pairs, matcher.selection, spacing_deg / 2.0 + 1e-9
    base = best = paper_score(pairs, k, sel, config.seed)
    total, steps = 0.0, []

    def view(offset: float, **info) -> tuple[Correspondences, dict]:
        a = angle + offset
        m = matcher.match_angles(current, [a], current_mask, keep_size)[a]
        step = {
            **info,
            "offset_deg": float(offset),
            "score": finite_or_none(paper_score(m, k, sel, config.seed)),
        }
        steps.append(step)
        return m, step

    searched = False
    fits = 0
    while fits < config.fine_steps:
        fits += 1
        inliers, fit = fit_residual(pairs, config, spacing_deg)
        if fit is not None and abs(fit) >= 0.05 and abs(total + fit) <= half:
            m, step = view(total + fit, how="fit", fit_deg=fit, inliers=inliers, pairs=len(pairs))
            step["kept"] = step["score"] is not None and step["score"] > best
            if step["kept"]:
                total, best, pairs = total + fit, step["score"], m
                continue
        else:
            steps.append(
                {
                    "how": "fit",
                    "fit_deg": finite_or_none(fit),
                    "inliers": inliers,
                    "pairs": len(pairs),
                    "offset_deg": None,
                    "score": None,
                    "kept": False,
                }
            )
        if searched or total != 0.0:
            break
        searched = True
        tried = []
        for o in config.fine_search:
            for off in (o, -o):
                if abs(off) <= half:
                    tried.append(view(off, how="search"))
        for _m, step in tried:
            step["kept"] = False
        good = [
            (st["score"], st["offset_deg"], m, st) for m, st in tried if st["score"] is not None
        ]
        if not good:
            break
        sc, off, m, st = max(good, key=lambda g: g[0])
        if not sc > best:
            break
        st["kept"] = True
        total, best, pairs = off, sc, m
    return {
        "residual_deg": float(total),
        "kept": bool(total != 0.0),
        "score": finite_or_none(base),
        "steps": steps,
    }


def _undecided(config, matches, cands, why: str) -> RotationResult:
    scores = {a: c.score for a, c in cands.items()}
    status = f"no decision: {why}"
    return RotationResult(
        0.0, scores, matches, config.score, cands, float("nan"), True, False, status
    )


def _legacy_dense(
    extractor: DenseExtractor,
    desired: Descriptors,
    current_rgb: np.ndarray,
    angles: list[float] | None = None,
    config: MatchConfig = MatchConfig(),
    seed: int = 0,
    desired_mask: np.ndarray | None = None,
    current_mask: np.ndarray | None = None,
) -> RotationResult:
    matcher = DenseCandidates(extractor, desired, config.cutoff, desired_mask)
    rc = RotationConfig(score="paper", seed=seed)
    return compensate_rotation(
        matcher, current_rgb, angles=angles, config=rc, current_mask=current_mask
    )


def _with_size(d: Descriptors, size: tuple[int, int]) -> Descriptors:
    return Descriptors(d.desc, (int(size[0]), int(size[1])), d.input_size, d.patch_size, d.stride)


# re-check in the simulators ---------------------------------------------------------------
#: When a simulator re-checks the roll (RecheckConfig.mode): never; only when the initial
#: decision's margin rule fired (RotationResult.recheck, or no decision); in every run.
RECHECK_MODES = ("off", "margin", "always")


@dataclass(frozen=True)
class RecheckConfig:
    """The simulators' re-check of the roll once the feature error stops falling (issue 16).

    mode: one of RECHECK_MODES. window, min_drop: the plateau rule (error_plateaued): the best
    feature error of the last `window` steps is not `min_drop` (relative) below the best
    before them. floor: the re-check waits while that best error is at most `floor` times the
    first feature error since the start (or the last re-check): a run whose error fell that far is
    taken as converging, not stuck (0: no such gate). max_rechecks: re-checks per run, rolled
    or not. Each re-check scores the candidate rolls from the current view with the run's
    RotationConfig (compensate_rotation, margin rule included); a candidate other than 0 that
    wins (relative margin above the score's margin threshold) rolls the camera by its angle
    plus, where the score fitted one (`geometric`), the residual rotation of its fit.
    """

    mode: str = "off"
    window: int = 30
    min_drop: float = 0.05
    floor: float = 0.25
    max_rechecks: int = 1

    def __post_init__(self) -> None:
        if self.mode not in RECHECK_MODES:
            raise ConfigError(
                f"rotation re-check must be one of {', '.join(RECHECK_MODES)}, got {self.mode!r}"
            )
        for name in ("window", "max_rechecks"):
            check_integer("rotation re-check", name, getattr(self, name), 1)
        for name in ("min_drop", "floor"):
            check_number("rotation re-check", name, getattr(self, name), 0.0, 1.0, hi_open=True)

    @property
    def enabled(self) -> bool:
        return self.mode != "off"


def error_plateaued(errors: Sequence[float], window: int, min_drop: float) -> bool:
    """Whether a feature error (one value per step, NaN where a step had no result) has
    stopped falling: the best finite value of the last `window` steps is not below
    (1 - min_drop) times the best finite value before them. False until there are `window`
    steps and at least one finite value before them, or when the last `window` have none."""
    e = np.asarray(errors, float)
    if window < 1 or len(e) <= window:
        return False
    last, before = e[-window:], e[:-window]
    if not np.isfinite(last).any() or not np.isfinite(before).any():
        return False
    return bool(np.nanmin(last) >= (1.0 - min_drop) * np.nanmin(before))


def _first_finite(e: np.ndarray) -> float:
    ok = np.flatnonzero(np.isfinite(e))
    return float(e[ok[0]]) if ok.size else float("nan")


class Recheck:
    """One run's re-check state: when it is due (`due`), what a new decision does (`decide`),
    and what happened (`events`, for the run's record). `start` is the step count at the
    last re-check (0 before any): the plateau rule and the floor look at the steps after it."""

    def __init__(self, config: RecheckConfig, rotation: RotationConfig, initial: RotationResult):
        self.config, self.rotation = config, rotation
        self.armed = config.enabled and (
            config.mode == "always" or initial.recheck or not initial.decided
        )
        self.start = 0
        self.events: list[dict] = []

    def due(self, errors: Sequence[float]) -> bool:
        """True when the run should score its rolls again after these errors (all of the
        run's steps so far): armed, re-checks left, and the errors since `start` plateaued
        above the floor."""
        c = self.config
        if not self.armed or len(self.events) >= c.max_rechecks:
            return False
        e = np.asarray(errors, float)[self.start :]
        if not error_plateaued(e, c.window, c.min_drop):
            return False
        first = _first_finite(e)
        return bool(np.nanmin(e[-c.window :]) > c.floor * first)

    def decide(self, result: RotationResult, errors: Sequence[float], **extra) -> float:
        """The roll (degrees, about the optical axis; 0.0: none) for a new decision from the
        current view, recorded in `events` with `extra` (e.g. the ideal angle). Every
        re-check, rolled or not, moves `start` to the next step (a fresh window)."""
        e = np.asarray(errors, float)
        best = result.candidates.get(result.angle_deg)
        rolled = bool(
            result.decided
            and result.angle_deg != 0.0
            and finite_or_none(result.margin) is not None
            and result.margin > self.rotation.margin_threshold
        )
        residual = best.fit_angle_deg if best is not None else None
        angle = result.angle_deg + (residual or 0.0) if rolled else 0.0
        tail = e[self.start :][-self.config.window :]
        self.events.append(
            {
                "iteration": len(e),
                "feature_error": finite_or_none(e[-1]) if len(e) else None,
                "window_best_error": finite_or_none(np.nanmin(tail))
                if np.isfinite(tail).any()
                else None,
                "rolled": rolled,
                "roll_deg": angle,
                "residual_deg": finite_or_none(residual) if rolled else None,
                **extra,
                **result.to_dict(),
            }
        )
        self.start = len(e)
        return float(angle)

    def record(self) -> dict:
        """The `rechecks` entry of the rotation record: the mode and every re-check."""
        return {"mode": self.config.mode, "armed": self.armed, "events": list(self.events)}

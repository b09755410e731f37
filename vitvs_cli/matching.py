"""Dense correspondences: cosine similarity -> best buddies -> cyclical distance -> random K.

Small pure steps (similarity, cyclical_distance = best_buddies, buddy_scores, select_pairs,
pairs_to_pixels) composed by `match_descriptors`. The tensor steps run on the descriptors'
device; only the seeded random selection and the pixel lookup use numpy.

For every desired patch u: v = NN_current(u), u' = NN_desired(v) (nearest neighbours by cosine
similarity). The cyclical distance D_u = -||u - u'|| is measured on the patch grid in (row, col)
units and min-max normalised to [0, 1] over the candidate patches; exact best buddies (u' = u)
score 1. Candidates at or above `cutoff` are kept and `num_pairs` of them are drawn at random
(seeded) for spatial spread. Foreground masks restrict both directions of the search.

Pixels are (u, v) = (column, row), (0, 0) at the centre of the top-left pixel.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from numbers import Real

import numpy as np
import torch

from .errors import ConfigError, ShapeError
from .features.base import Descriptors


@dataclass(frozen=True)
class Correspondences:
    """Matched points. desired_px, current_px: (N, 2) float64 (u, v); similarity: (N,).

    N may be 0 (nothing matched) or smaller than the number asked for; both are normal results.
    `candidates` is the number of pairs that passed the filter before the random selection.
    """

    desired_px: np.ndarray
    current_px: np.ndarray
    similarity: np.ndarray
    candidates: int = 0
    extra: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        n = len(self.similarity)
        if self.desired_px.shape != (n, 2) or self.current_px.shape != (n, 2):
            raise ShapeError(
                f"correspondences: desired_px {self.desired_px.shape}, current_px "
                f"{self.current_px.shape} and similarity ({n},) disagree"
            )

    def __len__(self) -> int:
        return len(self.similarity)

    @property
    def mean_similarity(self) -> float:
        """Mean similarity of the pairs, -inf when there are none."""
        return float(np.mean(self.similarity)) if len(self) else float("-inf")

    @classmethod
    def empty(cls, candidates: int = 0) -> Correspondences:
        z = np.zeros((0, 2))
        return cls(z, z.copy(), np.zeros(0), candidates)


@dataclass(frozen=True)
class MatchConfig:
    """num_pairs: K pairs to select; cutoff: minimum normalised cyclical distance (1 = exact
    best buddies)."""

    num_pairs: int = 24
    cutoff: float = 1.0

    def __post_init__(self) -> None:
        k = self.num_pairs
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
            raise ConfigError(f"num_pairs must be a positive integer, got {k!r}")
        object.__setattr__(self, "num_pairs", int(k))
        c = self.cutoff
        if isinstance(c, bool) or not isinstance(c, Real) or not 0.0 <= c <= 1.0:
            raise ConfigError(f"cutoff must be in [0, 1], got {c!r}")


# The steps, each a pure function on tensors of one device ------------------------------------
def _normalize(desc: torch.Tensor) -> torch.Tensor:
    return torch.nn.functional.normalize(desc.reshape(-1, desc.shape[-1]).float(), dim=1)


def similarity(
    desired_desc: torch.Tensor,
    current_desc: torch.Tensor,
    desired_valid: torch.Tensor | None = None,
    current_valid: torch.Tensor | None = None,
) -> torch.Tensor:
    """Cosine similarity (Nd, Nc) float32 of two descriptor grids (..., C), on their device.

    desired_valid (Nd,), current_valid (Nc,): bool, False = masked out; masked rows and columns
    are -inf so that no nearest neighbour lands on them.
    """
    sim = _normalize(desired_desc) @ _normalize(current_desc).T
    sim = sim.nan_to_num(nan=float("-inf"))  # a NaN descriptor is never anyone's neighbour
    if current_valid is not None:
        sim = sim.masked_fill(~current_valid.to(sim.device)[None, :], float("-inf"))
    if desired_valid is not None:
        sim = sim.masked_fill(~desired_valid.to(sim.device)[:, None], float("-inf"))
    return sim


def cyclical_distance(
    sim: torch.Tensor, grid: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """sim: (Nd, Nc) similarities (masked entries -inf). Returns (nn_d2c (Nd,), D (Nd,)).

    D_u = -||u - u'|| on the patch grid, un-normalised (0 for best buddies). On sim's device.
    """
    nn_d2c = sim.argmax(dim=1)  # (Nd,) u -> v
    nn_c2d = sim.argmax(dim=0)  # (Nc,) v -> u'
    u = torch.arange(sim.shape[0], device=sim.device)
    u_back = nn_c2d[nn_d2c]
    gw = grid[1]
    dr = (u // gw - u_back // gw).float()
    dc = (u % gw - u_back % gw).float()
    return nn_d2c, -torch.sqrt(dr * dr + dc * dc)


#: the best-buddy step: (nearest current patch per desired patch, cyclical distance).
best_buddies = cyclical_distance


def buddy_scores(dist: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Cyclical distances (Nd,) min-max normalised to [0, 1] over the valid patches (1 = exact
    best buddies; all 1 when every valid distance is the same)."""
    d_valid = dist[valid]
    lo, hi = d_valid.min(), d_valid.max()
    return torch.ones_like(dist) if hi - lo <= 0 else (dist - lo) / (hi - lo)


def select_pairs(
    score: torch.Tensor,
    valid: torch.Tensor,
    config: MatchConfig,
    rng: np.random.Generator,
) -> tuple[np.ndarray, int]:
    """(chosen desired patch indices (k,) int64 sorted, number of candidates).

    Candidates: valid patches with score >= cutoff; k = min(num_pairs, candidates) of them drawn
    at random without replacement (the only step on the CPU: numpy's generator).
    """
    keep = valid & (score >= config.cutoff - 1e-6)
    cand = torch.nonzero(keep).reshape(-1).cpu().numpy()
    if len(cand) == 0:
        return np.zeros(0, np.int64), 0
    k = min(config.num_pairs, len(cand))
    return np.sort(rng.choice(cand, size=k, replace=False)), len(cand)


def pairs_to_pixels(
    desired: Descriptors,
    current: Descriptors,
    sim: torch.Tensor,
    nn_d2c: torch.Tensor,
    chosen: np.ndarray,
    candidates: int,
) -> Correspondences:
    """Chosen desired patches and their nearest current patches as pixel correspondences."""
    if len(chosen) == 0:
        return Correspondences.empty(0)
    idx = torch.from_numpy(chosen).to(nn_d2c.device)
    chosen_c = nn_d2c[idx]
    d_px = desired.patch_centers_px().reshape(-1, 2)[chosen]
    c_px = current.patch_centers_px().reshape(-1, 2)[chosen_c.cpu().numpy()]
    s = sim[idx, chosen_c].double().cpu().numpy()
    return Correspondences(d_px, c_px, s, candidates)


def informative(desc: torch.Tensor) -> torch.Tensor:
    """(N,) bool of a descriptor grid (..., C): descriptors that can be compared -- finite, and
    not all zero. A featureless patch (an all-black or flat image gives zero SIFT histograms) or
    a NaN one (broken weights) has no direction, so its cosine similarity is meaningless."""
    flat = desc.reshape(-1, desc.shape[-1]).float()
    return torch.isfinite(flat).all(dim=1) & (flat.abs().amax(dim=1) > 0)


def grid_valid(desc: Descriptors, mask: np.ndarray | None) -> torch.Tensor:
    """(Gh * Gw,) bool on desc's device: patches at least half inside `mask` (all without one)
    whose descriptor is informative (see `informative`)."""
    m = desc.grid_mask(mask)
    t = torch.ones(desc.grid, dtype=torch.bool) if m is None else torch.from_numpy(m)
    return t.reshape(-1).to(desc.desc.device) & informative(desc.desc)


# The composed entry point ----------------------------------------------------------------------
def _check_pair(desired: Descriptors, current: Descriptors) -> None:
    if len(desired) != 1 or len(current) != 1:
        raise ShapeError(f"match: expected batch size 1, got {len(desired)} and {len(current)}")
    if desired.desc.shape[-1] != current.desc.shape[-1]:
        raise ShapeError(
            f"match: descriptor widths differ ({desired.desc.shape[-1]} vs "
            f"{current.desc.shape[-1]}); use the same backbone and beta for both images"
        )


def match_descriptors(
    desired: Descriptors,
    current: Descriptors,
    config: MatchConfig = MatchConfig(),
    rng: np.random.Generator | None = None,
    desired_mask: np.ndarray | None = None,
    current_mask: np.ndarray | None = None,
) -> Correspondences:
    """Best-buddy matching of one desired and one current descriptor grid.

    desired, current: Descriptors with batch size 1 (same descriptor width C; grids may differ),
    on one device: the similarity and best buddies are computed there.
    desired_mask, current_mask: optional (H, W) foreground masks of the original images.
    rng: generator for the random selection (default: seeded with 0).

    similarity -> cyclical_distance (best buddies) -> buddy_scores -> select_pairs ->
    pairs_to_pixels.
    """
    _check_pair(desired, current)
    rng = np.random.default_rng(0) if rng is None else rng
    valid_d = grid_valid(desired, desired_mask)
    valid_c = grid_valid(current, current_mask)
    if not bool(valid_d.any()) or not bool(valid_c.any()):
        return Correspondences.empty()
    sim = similarity(desired.desc, current.desc.to(desired.desc.device), valid_d, valid_c)
    nn_d2c, dist = cyclical_distance(sim, desired.grid)
    score = buddy_scores(dist, valid_d)
    chosen, n_cand = select_pairs(score, valid_d, config, rng)
    if n_cand == 0:
        return Correspondences.empty()
    return pairs_to_pixels(desired, current, sim, nn_d2c, chosen, n_cand)

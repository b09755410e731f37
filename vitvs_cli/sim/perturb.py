"""Per-run perturbation of the poster texture, after the authors' torchvision pipeline.

The texture (uint8) goes to float in [0, 1] and through, in this order:

1. RandomErasing(p, scale, ratio, value), torchvision semantics: with probability p, up to 10
   attempts of erase_area = area * U(scale) and aspect = exp(U(log ratio)),
   h = round(sqrt(erase_area * aspect)), w = round(sqrt(erase_area / aspect)) (Python's
   round, half to even); the first attempt with h < H and w < W is kept, its top-left row
   U{0..H-h}, column U{0..W-w}, and the rectangle is set to `value` in every channel.
   After 10 failed attempts nothing is erased.
2. ColorJitter(brightness, contrast), torchvision semantics: brightness factor
   U(1 - b, 1 + b), contrast factor U(1 - c, 1 + c) (lower bounds clipped at 0), applied in a
   random order; brightness is x * f, contrast is f x + (1 - f) m with m the mean grey of the
   image (torchvision's rgb_to_grayscale weights 0.2989 R + 0.587 G + 0.114 B), each clamped
   to [0, 1].
3. Additive Gaussian noise N(0, noise_std) per value, not clamped.

Then back to 8 bits by x * 255 and one of two modes:
- "authors": the authors' unclipped cast to uint8. On x86 a float -> uint8 cast (numpy's
  astype, torch's .to(torch.uint8); checked with numpy 2.4 and torch 2.13) truncates toward
  zero, as a C cast of float to int does, and keeps the low 8 bits, i.e. modulo 256:
  -3.7 -> -3 -> 253, 257.5 -> 257 -> 1, -260.3 -> 252. Implemented explicitly (np.trunc of
  x * 255 in float32, then mod 256) rather than relying on the cast, which is undefined
  behaviour for out-of-range values.
- "clipped": clipped to [0, 255], then truncated (the same as the cast for in-range values).

Random numbers come from numpy.random.default_rng(seed) (not torch's generator), so the
draws are the torchvision distributions, not torch's exact streams. Draw order: erase coin,
erase attempts, the jitter order (a permutation of 4 as torchvision's randperm(4), of which
only brightness = 0 and contrast = 1 are active), brightness factor, contrast factor, noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..config import StrictConfig
from ..errors import ConfigError, ShapeError

MODES = ("authors", "clipped")

#: torchvision's rgb_to_grayscale weights.
GREY_WEIGHTS = (0.2989, 0.587, 0.114)


def _check_mode(mode: str) -> str:
    if mode not in MODES:
        raise ConfigError(f"perturb: unknown mode {mode!r}; expected one of {', '.join(MODES)}")
    return mode


def _range(name: str, v) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in v)
    except (TypeError, ValueError):
        raise ConfigError(f"perturb: {name} must be a pair of numbers, got {v!r}") from None
    if not (0 < lo <= hi):
        raise ConfigError(f"perturb: {name} must satisfy 0 < low <= high, got {v!r}")
    return lo, hi


@dataclass(frozen=True)
class PerturbConfig(StrictConfig):
    """Parameters of the texture perturbation (the paper's defaults)."""

    config_name = "perturb"

    erase_p: float = 0.5
    erase_scale: tuple[float, float] = (0.02, 0.33)
    erase_ratio: tuple[float, float] = (0.3, 3.3)
    erase_value: float = 0.0
    brightness: float = 0.6
    contrast: float = 0.4
    noise_std: float = 0.05
    mode: str = "authors"

    def __post_init__(self) -> None:
        for name in ("erase_p", "erase_value", "brightness", "contrast", "noise_std"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(f"perturb: {name} must be a finite number, got {v!r}")
        if not isinstance(self.mode, str):
            raise ConfigError(f"perturb: mode must be a string, got {self.mode!r}")
        if not 0.0 <= self.erase_p <= 1.0:
            raise ConfigError(f"perturb: erase_p must be in [0, 1], got {self.erase_p!r}")
        object.__setattr__(self, "erase_scale", _range("erase_scale", self.erase_scale))
        object.__setattr__(self, "erase_ratio", _range("erase_ratio", self.erase_ratio))
        if self.erase_scale[1] > 1.0:
            raise ConfigError(f"perturb: erase_scale must be <= 1, got {self.erase_scale!r}")
        for name in ("brightness", "contrast", "noise_std"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"perturb: {name} must be >= 0, got {getattr(self, name)!r}")
        _check_mode(self.mode)


@dataclass(frozen=True)
class PerturbParams:
    """What one perturbation drew (for run logs).

    erased: (top, left, height, width) in texture pixels, or None when nothing was erased.
    order: the jitter ops in the order applied, e.g. ("contrast", "brightness").
    """

    erased: tuple[int, int, int, int] | None
    order: tuple[str, ...]
    brightness_factor: float
    contrast_factor: float
    noise_std: float
    mode: str


def erase_params(
    rng: np.random.Generator,
    height: int,
    width: int,
    scale: tuple[float, float],
    ratio: tuple[float, float],
) -> tuple[int, int, int, int] | None:
    """torchvision's RandomErasing.get_params: (top, left, h, w), or None after 10 misses."""
    area = height * width
    log_lo, log_hi = math.log(ratio[0]), math.log(ratio[1])
    for _ in range(10):
        erase_area = area * float(rng.uniform(scale[0], scale[1]))
        aspect = math.exp(float(rng.uniform(log_lo, log_hi)))
        h = int(round(math.sqrt(erase_area * aspect)))
        w = int(round(math.sqrt(erase_area / aspect)))
        if not (h < height and w < width):
            continue
        top = int(rng.integers(0, height - h + 1))
        left = int(rng.integers(0, width - w + 1))
        return top, left, h, w
    return None


def _blend(img: np.ndarray, other: float, factor: float) -> np.ndarray:
    return np.clip(factor * img + (1.0 - factor) * other, 0.0, 1.0)


def to_uint8(x: np.ndarray, mode: str = "authors") -> np.ndarray:
    """Float image in [0, 1] (values may lie outside) -> uint8 by x * 255 and `mode`."""
    _check_mode(mode)
    x = np.asarray(x)
    if not np.issubdtype(x.dtype, np.floating):
        x = x.astype(np.float64)
    y = x * x.dtype.type(255.0)  # in the input's precision, as torch/numpy would compute it
    if mode == "clipped":
        return np.trunc(np.clip(y, 0.0, 255.0)).astype(np.uint8)
    return np.mod(np.trunc(y), 256.0).astype(np.uint8)


def out_of_range_fraction(x) -> float:
    """Share of texels (H, W) with at least one channel whose x 255 value falls outside the
    8-bit range [0, 255] before the cast: the ones the authors' cast wraps around (and
    "clipped" clips). x: (H, W, 3) float array, or the (3, H, W) torch tensor of the authors'
    stream (channels first)."""
    y = np.asarray(x, dtype=np.float32)
    axis = 0 if y.ndim == 3 and y.shape[0] == 3 and y.shape[2] != 3 else -1
    t = np.trunc(y * np.float32(255.0))
    return float(np.mean(np.any((t < 0.0) | (t > 255.0), axis=axis)))


def perturb_float(
    texture: np.ndarray, seed: int, config: PerturbConfig | None = None
) -> tuple[np.ndarray, PerturbParams]:
    """The perturbed texture before the 8-bit conversion: ((H, W, 3) float32, params).

    Values are in [0, 1] after the colour jitter; the noise can take them outside.
    """
    cfg = PerturbConfig() if config is None else config
    texture = np.asarray(texture)
    if texture.ndim != 3 or texture.shape[2] != 3 or texture.dtype != np.uint8:
        raise ShapeError(
            f"perturb: expected an (H, W, 3) uint8 texture, got shape {texture.shape} "
            f"dtype {texture.dtype}"
        )
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ConfigError(f"perturb: seed must be an integer, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    img = texture.astype(np.float32) / np.float32(255.0)
    h, w = img.shape[:2]

    erased = None
    if rng.random() < cfg.erase_p:
        erased = erase_params(rng, h, w, cfg.erase_scale, cfg.erase_ratio)
        if erased is not None:
            top, left, eh, ew = erased
            img[top : top + eh, left : left + ew] = cfg.erase_value

    perm = rng.permutation(4)
    b = float(rng.uniform(max(0.0, 1 - cfg.brightness), 1 + cfg.brightness))
    c = float(rng.uniform(max(0.0, 1 - cfg.contrast), 1 + cfg.contrast))
    order = []
    for op in perm:
        if op == 0 and cfg.brightness > 0:
            img = _blend(img, 0.0, b)
            order.append("brightness")
        elif op == 1 and cfg.contrast > 0:
            img = _blend(img, grey_mean(img), c)
            order.append("contrast")

    if cfg.noise_std > 0:
        img = img + rng.normal(0.0, cfg.noise_std, img.shape).astype(np.float32)

    params = PerturbParams(
        erased=erased,
        order=tuple(order),
        brightness_factor=b,
        contrast_factor=c,
        noise_std=cfg.noise_std,
        mode=cfg.mode,
    )
    return img, params


def grey_mean(img: np.ndarray) -> float:
    """Mean of torchvision's grey image (0.2989 R + 0.587 G + 0.114 B) of (H, W, 3) floats."""
    wr, wg, wb = GREY_WEIGHTS
    return float(np.mean(wr * img[..., 0] + wg * img[..., 1] + wb * img[..., 2]))


def perturb_detailed(
    texture: np.ndarray, seed: int, config: PerturbConfig | None = None
) -> tuple[np.ndarray, PerturbParams]:
    """(perturbed texture (H, W, 3) uint8, the parameters drawn). See the module docstring."""
    cfg = PerturbConfig() if config is None else config
    img, params = perturb_float(texture, seed, cfg)
    return to_uint8(img, cfg.mode), params


def perturb(
    texture: np.ndarray,
    seed: int,
    mode: str | None = None,
    config: PerturbConfig | None = None,
) -> np.ndarray:
    """Perturbed copy (H, W, 3) uint8 of `texture`; `mode` (if given) overrides config.mode."""
    cfg = PerturbConfig() if config is None else config
    if mode is not None:
        cfg = replace(cfg, mode=mode)
    return perturb_detailed(texture, seed, cfg)[0]


# The authors' exact perturbed posters ----------------------------------------------------------
#: The seed of the authors' generate_perturbed_models.py (torch.manual_seed(489), once).
AUTHORS_SEED = 489


def _jitter_range(value: float) -> tuple[float, float] | None:
    """torchvision's ColorJitter._check_input for brightness/contrast: [max(1 - v, 0), 1 + v],
    or None (no draw, no op) when that is [1, 1]."""
    lo, hi = max(1.0 - float(value), 0.0), 1.0 + float(value)
    return None if lo == hi == 1.0 else (lo, hi)


def _blend_t(img1, img2, ratio: float):
    """torchvision _functional_tensor._blend for float images."""
    ratio = float(ratio)
    return (ratio * img1 + (1.0 - ratio) * img2).clamp(0, 1.0).to(img1.dtype)


def _grey_mean_t(img):
    """mean(rgb_to_grayscale(img)) over (C, H, W), keepdim: torchvision's contrast mean."""
    import torch

    r, g, b = img.unbind(dim=-3)
    grey = (0.2989 * r + 0.587 * g + 0.114 * b).to(img.dtype).unsqueeze(dim=-3)
    return torch.mean(grey, dim=(-3, -2, -1), keepdim=True)


def _authors_step(img, gen, shape: tuple[int, int, int], cfg: PerturbConfig):
    """One pass of the authors' Compose on the (3, H, W) float32 tensor `img` (or, with img
    None, only the draws, to advance `gen`), drawing from `gen` exactly as torchvision draws
    from torch's global generator:

    RandomErasing.forward: torch.rand(1) < p; get_params: up to 10 attempts of
    uniform_(scale) and uniform_(log ratio) (float32), h/w by Python's round, then
    randint(0, H - h + 1), randint(0, W - w + 1); erase to value. ColorJitter.get_params:
    randperm(4), uniform_(brightness), uniform_(contrast); forward applies brightness (id 0)
    and contrast (id 1) in the permutation's order. AddGaussianNoise: + randn(3, H, W) * std.
    """
    import torch

    c, h_img, w_img = shape
    if torch.rand(1, generator=gen) < cfg.erase_p:
        area = h_img * w_img
        log_ratio = torch.log(torch.tensor(cfg.erase_ratio))
        s0, s1 = cfg.erase_scale
        for _ in range(10):
            erase_area = area * torch.empty(1).uniform_(s0, s1, generator=gen).item()
            aspect = torch.exp(
                torch.empty(1).uniform_(float(log_ratio[0]), float(log_ratio[1]), generator=gen)
            ).item()
            h = int(round(math.sqrt(erase_area * aspect)))
            w = int(round(math.sqrt(erase_area / aspect)))
            if not (h < h_img and w < w_img):
                continue
            i = torch.randint(0, h_img - h + 1, size=(1,), generator=gen).item()
            j = torch.randint(0, w_img - w + 1, size=(1,), generator=gen).item()
            if img is not None:
                img = img.clone()
                img[..., i : i + h, j : j + w] = torch.tensor([float(cfg.erase_value)])[
                    :, None, None
                ]
            break
    fn_idx = torch.randperm(4, generator=gen)
    br, cr = _jitter_range(cfg.brightness), _jitter_range(cfg.contrast)
    b = None if br is None else float(torch.empty(1).uniform_(br[0], br[1], generator=gen))
    k = None if cr is None else float(torch.empty(1).uniform_(cr[0], cr[1], generator=gen))
    noise = torch.randn(shape, generator=gen)
    if img is None:
        return None
    for fn_id in fn_idx.tolist():
        if fn_id == 0 and b is not None:
            img = _blend_t(img, torch.zeros_like(img), b)
        elif fn_id == 1 and k is not None:
            img = _blend_t(img, _grey_mean_t(img), k)
    return img + noise * cfg.noise_std + 0.0


def _authors_to_uint8(img, mode: str) -> np.ndarray:
    """(3, H, W) float tensor -> (H, W, 3) uint8 as the authors' script: x 255 in float32,
    then numpy's float32 -> uint8 cast ("authors": truncation and wrap modulo 256, what the
    cast does on x86) or the same values clipped to [0, 255] ("clipped")."""
    y = (img.permute(1, 2, 0) * 255).numpy()
    if mode == "clipped":
        return np.trunc(np.clip(y, 0.0, 255.0)).astype(np.uint8)
    return np.mod(np.trunc(y), 256.0).astype(np.uint8)


class AuthorsTextures:
    """The authors' perturbed textures of one poster, by initial-pose index.

    texture i (1-based) of generate_perturbed_models.py is used for initial pose i - 1, so
    `get(k)` is the authors' texture k + 1. The stream is generated once per object, in order,
    with a private torch.Generator (torch's global generator is untouched); the generator's
    state before each texture is kept, so any index can be asked for again, or after a
    later one, without replaying the stream (a shard asking for poses 3, 7, 11, ... advances
    through the others by their random draws only).

    texture_rgb: (H, W, 3) uint8, the poster as the authors load it (cv2.imread in colour,
    BGR -> RGB). mode: "authors" (wrap-around cast) or "clipped" (the same draws, clipped).
    """

    def __init__(
        self,
        texture_rgb: np.ndarray,
        mode: str = "authors",
        seed: int = AUTHORS_SEED,
        config: PerturbConfig | None = None,
    ):
        import torch

        texture = np.asarray(texture_rgb)
        if texture.ndim != 3 or texture.shape[2] != 3 or texture.dtype != np.uint8:
            raise ShapeError(
                f"authors_textures: expected an (H, W, 3) uint8 texture, got shape "
                f"{texture.shape} dtype {texture.dtype}"
            )
        self.mode = _check_mode(mode)
        self.config = PerturbConfig() if config is None else config
        # TorchAugmentor: torch.from_numpy(I).float().clone() / 255, permuted to (3, H, W)
        self._x = (torch.from_numpy(np.ascontiguousarray(texture)).float().clone() / 255).permute(
            2, 0, 1
        )
        self._shape = tuple(self._x.shape)
        self._gen = torch.Generator().manual_seed(int(seed))
        self._states = [self._gen.get_state()]  # _states[k]: before texture k + 1

    def _state_before(self, k: int):
        while len(self._states) <= k:
            self._gen.set_state(self._states[-1])
            _authors_step(None, self._gen, self._shape, self.config)
            self._states.append(self._gen.get_state())
        return self._states[k]

    def float_image(self, pose_index: int):
        """The texture for initial pose `pose_index` before the x 255 cast: (3, H, W) float32."""
        k = int(pose_index)
        if k < 0:
            raise ConfigError(f"authors_textures: pose index must be >= 0, got {pose_index}")
        self._gen.set_state(self._state_before(k))
        img = _authors_step(self._x, self._gen, self._shape, self.config)
        if len(self._states) == k + 1:
            self._states.append(self._gen.get_state())
        return img

    def get(self, pose_index: int) -> np.ndarray:
        """The (H, W, 3) uint8 RGB texture for initial pose `pose_index` (0-based)."""
        return _authors_to_uint8(self.float_image(pose_index), self.mode)

    def get_detailed(self, pose_index: int) -> tuple[np.ndarray, float]:
        """(get(pose_index), out_of_range_fraction of its float image): the texture and the
        share of its texels that the 8-bit cast wraps (or clips)."""
        img = self.float_image(pose_index)
        return _authors_to_uint8(img, self.mode), out_of_range_fraction(img.numpy())


def authors_textures(texture_rgb: np.ndarray, n: int, mode: str = "authors"):
    """Yield the authors' first n perturbed textures ((H, W, 3) uint8 RGB) of `texture_rgb`, in
    order: the one for initial pose 0 first. See AuthorsTextures."""
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ConfigError(f"authors_textures: n must be an integer >= 0, got {n!r}")
    stream = AuthorsTextures(texture_rgb, mode)
    for k in range(int(n)):
        yield stream.get(k)

import math

import numpy as np
import pytest

from vitvs_cli.errors import ConfigError, ShapeError
from vitvs_cli.sim.perturb import (
    AuthorsTextures,
    PerturbConfig,
    authors_textures,
    erase_params,
    grey_mean,
    out_of_range_fraction,
    perturb,
    perturb_detailed,
    perturb_float,
    to_uint8,
)
from vitvs_cli.textures import poster

TEX = poster(0, size=(96, 128))
NO_JITTER = {"brightness": 0.0, "contrast": 0.0}


def test_deterministic_per_seed():
    np.testing.assert_array_equal(perturb(TEX, 3), perturb(TEX, 3))
    a, pa = perturb_detailed(TEX, 3)
    assert pa == perturb_detailed(TEX, 3)[1]
    np.testing.assert_array_equal(a, perturb(TEX, 3))


def test_different_seeds_differ():
    outs = [perturb(TEX, s) for s in range(4)]
    for i in range(4):
        for j in range(i + 1, 4):
            assert not np.array_equal(outs[i], outs[j])
    assert not np.array_equal(outs[0], TEX)


def test_input_is_not_modified():
    tex = TEX.copy()
    perturb(tex, 1, config=PerturbConfig(erase_p=1.0))
    np.testing.assert_array_equal(tex, TEX)


@pytest.mark.parametrize("seed", range(5))
def test_modes_are_clip_and_wrap_of_the_same_float_image(seed):
    x, _ = perturb_float(TEX, seed)
    y = np.trunc(x * np.float32(255.0))
    np.testing.assert_array_equal(
        perturb(TEX, seed, "clipped"), np.clip(y, 0, 255).astype(np.uint8)
    )
    np.testing.assert_array_equal(perturb(TEX, seed, "authors"), np.mod(y, 256).astype(np.uint8))
    assert perturb(TEX, seed).dtype == np.uint8


def test_wrap_mapping_on_crafted_values():
    x = np.array([-3.5, -3.0, -0.5, 0.0, 254.9, 255.0, 256.0, 257.5, 300.2, -260.3]) / 255.0
    np.testing.assert_array_equal(to_uint8(x, "authors"), [253, 253, 0, 0, 254, 255, 0, 1, 44, 252])
    np.testing.assert_array_equal(to_uint8(x, "clipped"), [0, 0, 0, 0, 254, 255, 255, 255, 255, 0])


def test_authors_mode_wraps_bright_pixels():
    # A white texture plus noise: about half the values exceed 255 and wrap to dark ones.
    white = np.full((64, 64, 3), 255, np.uint8)
    cfg = PerturbConfig(erase_p=0.0, **NO_JITTER)
    wrapped, clipped = perturb(white, 0, config=cfg), perturb(white, 0, "clipped", cfg)
    y = np.trunc(perturb_float(white, 0, cfg)[0] * np.float32(255.0))
    over = y >= 256
    assert 0.4 < over.mean() < 0.5
    assert (clipped[over] == 255).all()
    np.testing.assert_array_equal(wrapped[over], y[over] - 256)
    assert wrapped[over].max() < 60  # 4.7 sigma of the noise
    np.testing.assert_array_equal(wrapped[~over], clipped[~over])


def test_pipeline_matches_its_drawn_parameters():
    cfg = PerturbConfig(erase_p=1.0, noise_std=0.0)
    for seed in range(6):
        x, p = perturb_float(TEX, seed, cfg)
        ref = TEX.astype(np.float32) / 255.0
        top, left, h, w = p.erased
        ref[top : top + h, left : left + w] = 0.0
        for op in p.order:
            if op == "brightness":
                ref = np.clip(p.brightness_factor * ref, 0, 1)
            else:
                m = np.mean(0.2989 * ref[..., 0] + 0.587 * ref[..., 1] + 0.114 * ref[..., 2])
                ref = np.clip(p.contrast_factor * ref + (1 - p.contrast_factor) * m, 0, 1)
        np.testing.assert_allclose(x, ref, atol=1e-6)
        assert sorted(p.order) == ["brightness", "contrast"]


def test_jitter_factor_ranges_and_order():
    orders, bs, cs = set(), [], []
    for seed in range(200):
        _, p = perturb_float(TEX[:8, :8], seed)
        orders.add(p.order)
        bs.append(p.brightness_factor)
        cs.append(p.contrast_factor)
    assert orders == {("brightness", "contrast"), ("contrast", "brightness")}
    assert 0.4 <= min(bs) < 0.5 and 1.5 < max(bs) <= 1.6
    assert 0.6 <= min(cs) < 0.7 and 1.3 < max(cs) <= 1.4


def test_contrast_blends_towards_the_grey_mean():
    img = np.zeros((4, 4, 3), np.float32)
    img[..., 0] = 1.0  # pure red: grey mean 0.2989
    assert grey_mean(img) == pytest.approx(0.2989, abs=1e-7)
    tex = (img * 255).astype(np.uint8)
    x, p = perturb_float(tex, 5, PerturbConfig(erase_p=0, brightness=0, noise_std=0))
    f = p.contrast_factor
    np.testing.assert_allclose(
        x[0, 0],
        np.clip([f + (1 - f) * 0.2989, (1 - f) * 0.2989, (1 - f) * 0.2989], 0, 1),
        atol=1e-6,
    )


def test_noise_std():
    grey = np.full((128, 128, 3), 128, np.uint8)
    x, _ = perturb_float(grey, 0, PerturbConfig(erase_p=0.0, **NO_JITTER))
    assert np.std(x - 128 / 255) == pytest.approx(0.05, rel=0.02)


def test_erase_rectangle_statistics():
    rng = np.random.default_rng(0)
    H, W = 768, 1024
    area = H * W
    fracs, ratios = [], []
    for _ in range(2000):
        top, left, h, w = erase_params(rng, H, W, (0.02, 0.33), (0.3, 3.3))
        assert 0 <= top <= H - h and 0 <= left <= W - w and 0 < h < H and 0 < w < W
        slack = 0.5 * (h + w + 1) + 0.25  # from rounding h and w to integers
        assert 0.02 * area - slack <= h * w <= 0.33 * area + slack
        fracs.append(h * w / area)
        ratios.append(h / w)
    fracs = np.array(fracs)
    # The accepted areas spread over the whole scale range (misses drop big, extreme ones).
    assert fracs.min() < 0.03 and fracs.max() > 0.3
    assert 0.3 * 0.9 < min(ratios) < 0.4 and 2.5 < max(ratios) < 3.3 * 1.1


def test_erase_probability_and_rectangle_in_the_output():
    cfg = PerturbConfig(noise_std=0.0, **NO_JITTER)
    n_erased = 0
    for seed in range(200):
        out, p = perturb_detailed(TEX, seed, cfg)
        if p.erased is None:
            np.testing.assert_array_equal(out, TEX)
            continue
        n_erased += 1
        top, left, h, w = p.erased
        assert (out[top : top + h, left : left + w] == 0).all()
        keep = np.ones(TEX.shape[:2], bool)
        keep[top : top + h, left : left + w] = False
        np.testing.assert_array_equal(out[keep], TEX[keep])
        assert 0.02 - 0.05 <= h * w / TEX[..., 0].size <= 0.33 + 0.05
    assert 70 <= n_erased <= 130  # p = 0.5; 200 draws, beyond 4 sigma otherwise


def test_erase_gives_up_after_ten_misses():
    rng = np.random.default_rng(0)
    assert erase_params(rng, 10, 10, (0.99, 1.0), (1.0, 1.0)) is None
    cfg = PerturbConfig(
        erase_p=1.0, erase_scale=(0.99, 1.0), erase_ratio=(1.0, 1.0), noise_std=0.0, **NO_JITTER
    )
    out, p = perturb_detailed(TEX, 0, cfg)
    assert p.erased is None
    np.testing.assert_array_equal(out, TEX)


def test_bad_mode_raises():
    with pytest.raises(ConfigError, match="unknown mode 'wrap'"):
        perturb(TEX, 0, mode="wrap")
    with pytest.raises(ConfigError, match="unknown mode"):
        PerturbConfig(mode="clip")
    with pytest.raises(ConfigError, match="unknown mode"):
        to_uint8(np.zeros(3), "floor")


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"erase_p": 1.5}, "erase_p"),
        ({"erase_p": "a"}, "erase_p"),
        ({"erase_scale": (0.3, 0.1)}, "erase_scale"),
        ({"erase_ratio": 2.0}, "erase_ratio"),
        ({"noise_std": -0.1}, "noise_std"),
    ],
)
def test_bad_config_raises(kw, match):
    with pytest.raises(ConfigError, match=match):
        PerturbConfig(**kw)


def test_config_from_dict():
    assert PerturbConfig.from_dict({"noise_std": 0.1}).noise_std == 0.1
    assert PerturbConfig.from_dict(PerturbConfig().to_dict()) == PerturbConfig()
    with pytest.raises(ConfigError, match="unknown option.*sigma"):
        PerturbConfig.from_dict({"sigma": 0.1})


def test_bad_inputs_raise():
    with pytest.raises(ShapeError, match=r"\(4, 4\)"):
        perturb(np.zeros((4, 4), np.uint8), 0)
    with pytest.raises(ShapeError, match="float64"):
        perturb(np.zeros((4, 4, 3)), 0)
    with pytest.raises(ConfigError, match="seed"):
        perturb(TEX, 1.5)


# The authors' exact textures ------------------------------------------------------------------
class _LiteralAuthors:
    """generate_perturbed_models.py step by step, following torchvision's RandomErasing,
    ColorJitter and _functional_tensor source literally, on torch's GLOBAL generator."""

    def __init__(self):
        self.erased, self.orders = 0, set()

    def erasing(self, img):
        import torch

        if torch.rand(1) < 0.5:
            value = [float(0)]
            img_h, img_w = img.shape[-2], img.shape[-1]
            area = img_h * img_w
            log_ratio = torch.log(torch.tensor((0.3, 3.3)))
            for _ in range(10):
                erase_area = area * torch.empty(1).uniform_(0.02, 0.33).item()
                aspect_ratio = torch.exp(torch.empty(1).uniform_(log_ratio[0], log_ratio[1])).item()
                h = int(round(math.sqrt(erase_area * aspect_ratio)))
                w = int(round(math.sqrt(erase_area / aspect_ratio)))
                if not (h < img_h and w < img_w):
                    continue
                v = torch.tensor(value)[:, None, None]
                i = torch.randint(0, img_h - h + 1, size=(1,)).item()
                j = torch.randint(0, img_w - w + 1, size=(1,)).item()
                img = img.clone()
                img[..., i : i + h, j : j + w] = v
                self.erased += 1
                return img
        return img

    @staticmethod
    def blend(img1, img2, ratio):
        ratio = float(ratio)
        return (ratio * img1 + (1.0 - ratio) * img2).clamp(0, 1.0).to(img1.dtype)

    def jitter(self, img):
        import torch

        fn_idx = torch.randperm(4)
        b = float(torch.empty(1).uniform_(1 - 0.6, 1 + 0.6))
        c = float(torch.empty(1).uniform_(1 - 0.4, 1 + 0.4))
        order = []
        for fn_id in fn_idx:
            if fn_id == 0:
                img = self.blend(img, torch.zeros_like(img), b)
                order.append("b")
            elif fn_id == 1:
                r, g, bl = img.unbind(dim=-3)
                grey = (0.2989 * r + 0.587 * g + 0.114 * bl).to(img.dtype).unsqueeze(dim=-3)
                mean = torch.mean(grey.to(img.dtype), dim=(-3, -2, -1), keepdim=True)
                img = self.blend(img, mean, c)
                order.append("c")
        self.orders.add("".join(order))
        return img

    def __call__(self, texture, n):
        import torch

        torch.manual_seed(489)
        out = []
        for _ in range(n):
            t = torch.from_numpy(texture).float().clone() / 255
            t = t.permute(2, 0, 1).unsqueeze(0)[0]
            t = self.jitter(self.erasing(t))
            t = t + torch.randn(t.size(), device=t.device) * 0.05 + 0.0
            y = (t.permute(1, 2, 0).unsqueeze(0) * 255).cpu().numpy()[0]
            out.append(y)
        return out


def _numpy_cast(y):
    """numpy's own float32 -> uint8 cast on this machine (what the authors' script did)."""
    with np.errstate(invalid="ignore"):
        return y.astype(np.uint8)


def test_authors_textures_match_the_literal_reference():
    import torch

    tex = poster(0, size=(72, 96))
    before = torch.get_rng_state()
    ours = list(authors_textures(tex, 10))
    assert torch.equal(torch.get_rng_state(), before)  # the global generator is untouched
    ref = _LiteralAuthors()
    floats = ref(tex, 10)
    torch.set_rng_state(before)
    # the reference went through both branches: erasing, and both jitter orders
    assert 0 < ref.erased < 10 and ref.orders == {"bc", "cb"}
    assert any(((y < 0) | (y >= 256)).any() for y in floats)  # some values wrap
    for a, y in zip(ours, floats, strict=True):
        assert a.dtype == np.uint8 and a.shape == tex.shape
        np.testing.assert_array_equal(a, np.mod(np.trunc(y), 256).astype(np.uint8))
        np.testing.assert_array_equal(a, _numpy_cast(y))
    clipped = list(authors_textures(tex, 10, mode="clipped"))
    for a, y in zip(clipped, floats, strict=True):
        np.testing.assert_array_equal(a, np.clip(y, 0, 255).astype(np.uint8))


def test_authors_textures_by_index_in_any_order():
    tex = poster(0, size=(48, 64))
    seq = list(authors_textures(tex, 7))
    stream = AuthorsTextures(tex)
    for k in (6, 2, 0, 6, 3, 5, 1, 4):
        np.testing.assert_array_equal(stream.get(k), seq[k])
    assert len({a.tobytes() for a in seq}) == 7


def test_out_of_range_fraction_counts_texels_with_any_channel_outside_the_8_bit_range():
    x = np.full((2, 5, 3), 0.5, np.float32)
    x[0, 0, 0] = -0.001  # x 255 = -0.255: truncates to -0 -> in range
    x[0, 1, 1] = -0.01  # -2.55 -> -2: wraps
    x[0, 2, 2] = 1.0  # 255: in range
    x[1, 0, :] = 1.01  # 257.55 in all three channels: one texel
    assert out_of_range_fraction(x) == 2 / 10
    assert out_of_range_fraction(np.moveaxis(x, -1, 0)) == 2 / 10  # channels first


def test_authors_get_detailed_gives_the_texture_and_the_share_the_cast_changes():
    tex = poster(0, size=(48, 64))
    for mode in ("authors", "clipped"):
        stream = AuthorsTextures(tex, mode=mode)
        for k in (3, 0):
            img, frac = stream.get_detailed(k)
            np.testing.assert_array_equal(img, stream.get(k))
            y = np.trunc(stream.float_image(k).permute(1, 2, 0).numpy() * np.float32(255))
            changed = np.any(np.clip(y, 0, 255) != y, axis=-1)
            assert frac == changed.mean() and 0 < frac < 1


def test_authors_textures_against_torchvision_if_it_imports():
    try:
        import torch
        from torchvision.transforms import ColorJitter, Compose, RandomErasing
    except Exception:  # noqa: BLE001 - torchvision missing or built for another torch
        pytest.skip("torchvision does not import beside this torch")

    class Noise:
        def __call__(self, t):
            return t + torch.randn(t.size(), device=t.device) * 0.05 + 0.0

    aug = Compose(
        [
            RandomErasing(p=0.5, scale=(0.02, 0.33), ratio=(0.3, 3.3), value=0, inplace=False),
            ColorJitter(brightness=0.6, contrast=0.4),
            Noise(),
        ]
    )
    tex = poster(0, size=(72, 96))
    state = torch.get_rng_state()
    torch.manual_seed(489)
    ref = []
    for _ in range(6):
        t = aug((torch.from_numpy(tex).float().clone() / 255).permute(2, 0, 1))
        ref.append(_numpy_cast((t.permute(1, 2, 0) * 255).numpy()))
    torch.set_rng_state(state)
    for a, b in zip(authors_textures(tex, 6), ref, strict=True):
        np.testing.assert_array_equal(a, b)


def test_authors_textures_rejects_bad_input():
    with pytest.raises(ShapeError, match="uint8"):
        AuthorsTextures(np.zeros((8, 8, 3), np.float32))
    with pytest.raises(ConfigError, match="mode"):
        AuthorsTextures(TEX, mode="wrap")
    with pytest.raises(ConfigError, match="n must be"):
        list(authors_textures(TEX, -1))

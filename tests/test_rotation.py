import cv2
import numpy as np
import pytest

from vitvs_cli import textures
from vitvs_cli.features import DenseExtractor
from vitvs_cli.rotation import candidate_angles, compensate_rotation, rotate_image


def test_candidate_angles():
    assert candidate_angles(4) == [0.0, 90.0, 180.0, -90.0]
    assert candidate_angles(8)[:3] == [0.0, 45.0, 90.0]
    with pytest.raises(Exception, match="positive integer"):
        candidate_angles(0)


def test_rotate_image_is_counter_clockwise():
    im = np.zeros((2, 3), np.uint8)
    im[0, 2] = 1  # top-right
    r = rotate_image(im, 90)
    assert r.shape == (3, 2) and r[0, 0] == 1  # right edge goes to the top: counter-clockwise
    assert rotate_image(rotate_image(im, 90), -90).tolist() == im.tolist()


def test_rotate_image_interpolates_grey_and_keeps_masks_binary():
    grey = np.tile(np.arange(0, 200, 2, dtype=np.uint8), (100, 1))  # even values only
    r = rotate_image(grey, 45, border=128)
    assert (r % 2 == 1).any()  # bilinear blends neighbours; nearest would keep them even
    m = rotate_image(grey > 100, 45)
    assert m.dtype == bool


# Three textures that differ in kind: the built-in poster, a coarser poster of another seed,
# and a smooth-noise-only texture with a few lines.
def _textures():
    a = cv2.resize(textures.poster(3), (640, 480), interpolation=cv2.INTER_AREA)
    b = cv2.resize(textures.poster(11, size=(384, 512)), (640, 480), interpolation=cv2.INTER_CUBIC)
    rng = np.random.default_rng(7)
    c = (textures._noise(rng, 480, 640) * 255).astype(np.uint8)
    for _ in range(40):
        p = tuple(int(x) for x in rng.integers(0, 480, 2))
        q = tuple(int(x) for x in rng.integers(0, 640, 2))
        cv2.line(c, p, q, tuple(int(x) for x in rng.integers(0, 256, 3)), 3)
    return {"poster": a, "coarse-poster": b, "noise-lines": c}


TEXTURES = _textures()


@pytest.mark.parametrize("name", list(TEXTURES))
def test_true_angle_wins(dense_sift, name):
    desired = TEXTURES[name]
    ex = DenseExtractor(dense_sift, beta=1)
    D = ex.describe([desired])
    for true in (0.0, 90.0, 180.0, -90.0):
        # the current view is the desired one rotated by -true: rotating back by +true fixes it
        current = rotate_image(desired, -true)
        res = compensate_rotation(ex, D, current)
        assert res.angle_deg == true, (name, true, res.scores)
        assert set(res.scores) == {0.0, 90.0, 180.0, -90.0}

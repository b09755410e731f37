from pathlib import Path

import cv2
import numpy as np
import pytest

from vitvs_cli.camera import D435I_COLOR
from vitvs_cli.errors import ConfigError, InputFileError, ShapeError
from vitvs_cli.geometry import invert, make_T
from vitvs_cli.sim.poses import _rot_x, look_at_xforward, xforward_to_opencv
from vitvs_cli.sim.poster import PosterRenderer, minification, mip_levels, warp_mipmap
from vitvs_cli.sim.scene import DEFAULT_SCENE_FILE, SceneConfig, load_scene

SCENE = SceneConfig()


def look_at_pose(p, look, roll: float = 0.0) -> np.ndarray:
    R = look_at_xforward(np.array([p], float), np.array([look], float)) @ _rot_x(np.array([roll]))
    return make_T(xforward_to_opencv(R)[0], np.asarray(p, float))


# Poses that see the whole poster, tilted and rolled so no edge is axis-aligned.
TILTED = [
    ((0.3, -0.2, 1.1), (0.02, -0.03, 0.01), 0.4),
    ((-0.4, 0.3, 1.2), (0.0, 0.0, 0.01), -1.0),
    ((0.1, 0.5, 1.0), (0.05, 0.0, 0.01), 2.5),
]


def quadrant_texture(h: int = 300, w: int = 400) -> np.ndarray:
    """Red top-left, green top-right, blue bottom-left, yellow bottom-right."""
    tex = np.zeros((h, w, 3), np.uint8)
    tex[: h // 2, : w // 2] = (255, 0, 0)
    tex[: h // 2, w // 2 :] = (0, 255, 0)
    tex[h // 2 :, : w // 2] = (0, 0, 255)
    tex[h // 2 :, w // 2 :] = (255, 255, 0)
    return tex


def project_world(T_world_cam: np.ndarray, X: np.ndarray) -> np.ndarray:
    T = invert(T_world_cam)
    return D435I_COLOR.project(X @ T[:3, :3].T + T[:3, 3])


def edge_corners(img: np.ndarray, approx: np.ndarray) -> np.ndarray:
    """Corners (4, 2) of a bright quadrilateral on a dark ground, measured in the image.

    Each edge (near the `approx` polygon) is located at sub-pixel precision by the half-level
    crossing of intensity profiles across it; a line is fitted per edge and adjacent lines
    are intersected. `approx` only selects where to look.
    """
    img = img.astype(np.float32)
    offs = np.linspace(-4.0, 4.0, 161)
    lines = []
    for k in range(4):
        a, b = approx[k], approx[(k + 1) % 4]
        length = np.linalg.norm(b - a)
        d = (b - a) / length
        n = np.array([-d[1], d[0]])
        q = a + np.arange(8.0, length - 8.0)[:, None] * d
        s = q[:, None, :] + offs[None, :, None] * n
        prof = cv2.remap(
            img, s[..., 0].astype(np.float32), s[..., 1].astype(np.float32), cv2.INTER_LINEAR
        )
        pts = []
        for qi, p in zip(q, prof, strict=True):
            half = 0.5 * (p.min() + p.max())
            j = np.nonzero(np.diff(np.sign(p - half)))[0]
            if len(j) == 1:
                j = j[0]
                t = offs[j] + (half - p[j]) / (p[j + 1] - p[j]) * (offs[j + 1] - offs[j])
                pts.append(qi + t * n)
        pts = np.array(pts)
        assert len(pts) > 50
        c = pts.mean(0)
        lines.append((c, np.linalg.svd(pts - c)[2][0]))
    out = []
    for k in range(4):
        (c1, d1), (c2, d2) = lines[k - 1], lines[k]
        st = np.linalg.solve(np.column_stack([d1, -d2]), c2 - c1)
        out.append(c1 + st[0] * d1)
    return np.array(out)


@pytest.mark.parametrize("tex_size", [(300, 400), (768, 1024)])
@pytest.mark.parametrize("p, look, roll", TILTED)
def test_corners_land_on_projected_corners(tex_size, p, look, roll):
    scene = SCENE.with_overrides(background_grey=0)
    renderer = PosterRenderer(scene, np.full((*tex_size, 3), 255, np.uint8))
    T = look_at_pose(p, look, roll)
    frame = renderer.render(T)
    predicted = project_world(T, scene.poster_corners_world())
    assert predicted.min() > 10 and predicted[:, 0].max() < 630 and predicted[:, 1].max() < 470
    measured = edge_corners(frame.rgb[..., 0], predicted + np.array([1.0, -1.0]))
    # The issue asks for <= 0.5 px; 0.2 px also catches a half-pixel convention slip.
    assert np.abs(measured - predicted).max() <= 0.2
    # The mask is the same quadrilateral.
    inside = cv2.pointPolygonTest(predicted.astype(np.float32), (320.0, 240.0), False) > 0
    assert frame.mask[240, 320] == inside
    assert frame.mask.sum() == pytest.approx(
        cv2.contourArea(predicted.astype(np.float32)), rel=0.01
    )


def test_corners_of_a_textured_poster_have_their_colours():
    renderer = PosterRenderer(SCENE, quadrant_texture())
    T = look_at_pose(*TILTED[1])
    frame = renderer.render(T)
    corners = project_world(T, SCENE.poster_corners_world())
    centre = corners.mean(0)
    colours = [(255, 0, 0), (0, 255, 0), (255, 255, 0), (0, 0, 255)]  # TL, TR, BR, BL
    for c, colour in zip(corners, colours, strict=True):
        u, v = np.round(c + 0.1 * (centre - c)).astype(int)
        np.testing.assert_array_equal(frame.rgb[v, u], colour)


@pytest.mark.parametrize("p, look, roll", [*TILTED, ((0.5, -0.6, 0.5), (0.0, 0.1, 0.01), 1.2)])
def test_depth_is_the_plane_depth(p, look, roll):
    renderer = PosterRenderer(SCENE)
    T = look_at_pose(p, look, roll)
    depth = renderer.render(T).depth
    assert depth.dtype == np.float32 and depth.shape == (480, 640)
    rng = np.random.default_rng(0)
    v, u = rng.integers(0, 480, 300), rng.integers(0, 640, 300)
    # Independent ray-plane intersection in the world frame, then back to the camera.
    rays_cam = np.column_stack([(u - 320.0) / 502.3016, (v - 240.0) / 502.3016, np.ones(300)])
    rays = rays_cam @ T[:3, :3].T
    lam = (SCENE.poster_z_m - T[2, 3]) / rays[:, 2]
    X = T[:3, 3] + lam[:, None] * rays
    Z = (X @ invert(T)[:3, :3].T + invert(T)[:3, 3])[:, 2]
    np.testing.assert_allclose(depth[v, u], Z, rtol=1e-5)


def test_desired_view_is_upright_and_filled():
    renderer = PosterRenderer(SCENE, quadrant_texture())
    frame = renderer.render(SCENE.T_world_desired)
    assert frame.mask.all()
    np.testing.assert_array_equal(frame.rgb[0, 0], (255, 0, 0))  # texture top-left
    np.testing.assert_array_equal(frame.rgb[0, -1], (0, 255, 0))
    np.testing.assert_array_equal(frame.rgb[-1, 0], (0, 0, 255))
    np.testing.assert_array_equal(frame.rgb[-1, -1], (255, 255, 0))
    np.testing.assert_allclose(frame.depth, 0.60, rtol=1e-6)
    # The poster centre is on the optical axis; the poster is wider than the view, barely.
    H = renderer.homography(SCENE.T_world_desired)
    c = H @ [199.5, 149.5, 1.0]
    np.testing.assert_allclose(c[:2] / c[2], [320.0, 240.0], atol=1e-9)
    corners = project_world(SCENE.T_world_desired, SCENE.poster_corners_world())
    np.testing.assert_allclose(corners[0], [320 - 0.4 / 0.6 * 502.3016, 240 - 0.3 / 0.6 * 502.3016])
    assert corners[0, 0] < -0.5 and corners[0, 1] < -0.5


def test_default_texture_desired_view():
    frame = PosterRenderer().render(SCENE.T_world_desired)
    assert frame.rgb.shape == (480, 640, 3) and frame.rgb.dtype == np.uint8
    assert frame.mask.all() and frame.rgb.std() > 20


def test_looking_away_gives_empty_mask_and_zero_depth():
    renderer = PosterRenderer(SCENE)
    T = make_T(np.eye(3), [0.0, 0.0, 0.61])  # optical axis = world +z, away from the poster
    frame = renderer.render(T)
    assert not frame.mask.any()
    assert (frame.depth == 0).all()
    assert (frame.rgb == SCENE.background_grey).all()


def test_camera_in_the_plane_sees_it_edge_on():
    renderer = PosterRenderer(SCENE)
    T = look_at_pose((0.0, 0.0, SCENE.poster_z_m), (0.0, 1.0, SCENE.poster_z_m))
    frame = renderer.render(T)
    assert not frame.mask.any() and (frame.depth == 0).all()


def test_horizon_in_view_splits_the_image():
    renderer = PosterRenderer(SCENE)
    # Looking almost horizontally: the plane fills the bottom, nothing above the horizon.
    T = look_at_pose((-1.5, 0.0, 0.2), (1.5, 0.0, 0.0))
    frame = renderer.render(T)
    assert (frame.depth[-1] > 0).all() and (frame.depth[0] == 0).all()
    assert not frame.mask[frame.depth == 0].any()
    assert (frame.rgb[frame.depth == 0] == SCENE.background_grey).all()
    assert frame.mask.any()
    # The horizon row: where the ray direction is parallel to the plane.
    rows = np.nonzero((frame.depth > 0).all(axis=1))[0]
    v = np.arange(480)
    ray_z = (T[:3, :3] @ np.stack([np.zeros(480), (v - 240.0) / 502.3016, np.ones(480)]))[2]
    assert rows.min() == np.nonzero(ray_z < 0)[0].min()


def test_texture_swap_per_call_and_per_renderer():
    renderer = PosterRenderer(SCENE)
    T = look_at_pose(*TILTED[0])
    other = quadrant_texture(120, 160)
    a = renderer.render(T, texture=other)
    b = renderer.with_texture(other).render(T)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.mask, b.mask)
    assert not np.array_equal(a.rgb, renderer.render(T).rgb)
    np.testing.assert_array_equal(renderer.render(T).rgb, PosterRenderer(SCENE).render(T).rgb)


HORIZON = ((-1.5, 0.0, 0.2), (1.5, 0.0, 0.0), 0.0)  # plane at the bottom, nothing above


@pytest.mark.parametrize("pose", [*TILTED, HORIZON])
def test_grey_render_is_the_grey_of_the_colour_render(pose):
    renderer = PosterRenderer(SCENE)
    T = look_at_pose(*pose)
    colour, grey = renderer.render(T), renderer.render(T, grey=True)
    assert grey.is_grey and grey.image.shape == (480, 640) and grey.image.dtype == np.uint8
    expected = cv2.cvtColor(colour.rgb, cv2.COLOR_RGB2GRAY).astype(int)
    diff = np.abs(grey.image.astype(int) - expected)
    # linear warp and linear grey conversion commute up to rounding, except where the bilinear
    # taps straddle the poster edge (the alpha-weighted colour vs the grey background)
    assert np.mean(diff <= 1) > 0.999
    # depth and mask are the same (lazily computed for the grey frame)
    np.testing.assert_array_equal(grey.mask, colour.mask)
    np.testing.assert_array_equal(grey.depth, colour.depth)
    with pytest.raises(ValueError, match="grey"):
        grey.rgb  # noqa: B018


@pytest.mark.parametrize("pose", [*TILTED, HORIZON])
def test_depth_at_is_the_depth_image_at_the_nearest_pixel(pose):
    renderer = PosterRenderer(SCENE)
    frame = renderer.render(look_at_pose(*pose), grey=True)
    rng = np.random.default_rng(0)
    px = np.column_stack([rng.uniform(-0.49, 639.49, 500), rng.uniform(-0.49, 479.49, 500)])
    u, v = np.rint(px).astype(int).T
    np.testing.assert_array_equal(frame.depth_at(px), frame.depth[v, u])  # bit-identical
    outside = frame.depth_at(np.array([[-0.6, 10.0], [640.0, 10.0], [10.0, 480.0]]))
    assert np.isnan(outside).all()


def test_looking_away_grey_and_depth_at():
    renderer = PosterRenderer(SCENE)
    frame = renderer.render(make_T(np.eye(3), [0.0, 0.0, 0.61]), grey=True)
    assert (frame.image == SCENE.background_grey).all() and not frame.mask.any()
    assert (frame.depth_at(np.array([[320.0, 240.0]])) == 0).all()


def test_render_input_errors():
    renderer = PosterRenderer(SCENE)
    with pytest.raises(ShapeError, match=r"\(3, 4\)"):
        renderer.render(np.eye(4)[:3])
    with pytest.raises(ShapeError, match="texture.*\\(10, 10\\)"):
        renderer.render(np.eye(4), texture=np.zeros((10, 10), np.uint8))
    with pytest.raises(ShapeError, match="float32"):
        PosterRenderer(SCENE, np.zeros((10, 10, 3), np.float32))


# --- scene files ---------------------------------------------------------------------------

SCENE_TEXT = DEFAULT_SCENE_FILE.read_text()


def test_scene_file_equals_defaults():
    assert load_scene() == SceneConfig()
    assert load_scene(DEFAULT_SCENE_FILE).intrinsics == D435I_COLOR
    np.testing.assert_array_equal(SceneConfig().T_world_desired[:3, 3], [0.0, 0.0, 0.61])


@pytest.mark.parametrize(
    "old, new, match",
    [
        (
            "z_m = 0.01",
            "z_m = 0.01\ncolour = 3",
            r"unknown key\(s\) poster\.colour; known: poster\.background_grey, poster\.height_m",
        ),
        ("[desired]", "[lights]\nn = 1\n[desired]", r"unknown section\(s\) lights"),
        ("width_m = 0.8", "width_m = '0.8'", r"poster\.width_m: expected a number"),
        ("background_grey = 128", "background_grey = 12.5", r"poster\.background_grey: expected"),
        ("background_grey = 128", "background_grey = 300", r"poster\.background_grey must be"),
        ("width = 640", "width = true", r"camera\.width: expected an integer"),
        ("height_m = 0.60", "", r"missing key desired\.height_m"),
        ("height_m = 0.60", "height_m = -1.0", r"desired\.height_m must be"),
        ("fx = 502.3016", "fx = 0", r"camera: fx and fy must be > 0"),
        ("[camera]", "[camera\n", r"not valid TOML"),
    ],
)
def test_scene_file_errors_name_file_and_key(tmp_path: Path, old, new, match):
    assert old in SCENE_TEXT
    path = tmp_path / "bad.toml"
    path.write_text(SCENE_TEXT.replace(old, new, 1))
    with pytest.raises(InputFileError, match=match) as info:
        load_scene(path)
    assert str(info.value).startswith(str(path))
    assert "\n" not in str(info.value)


def test_scene_file_missing(tmp_path: Path):
    with pytest.raises(InputFileError, match="file not found"):
        load_scene(tmp_path / "nope.toml")


def test_scene_poster_image_is_relative_to_the_file(tmp_path: Path):
    tex = quadrant_texture(60, 80)
    cv2.imwrite(str(tmp_path / "quad.png"), cv2.cvtColor(tex, cv2.COLOR_RGB2BGR))
    path = tmp_path / "scene.toml"
    path.write_text(SCENE_TEXT.replace('# image = "poster.png"', 'image = "quad.png"'))
    scene = load_scene(path)
    assert scene.poster_image == tmp_path / "quad.png"
    np.testing.assert_array_equal(scene.load_texture(), tex)
    missing = scene.with_overrides(poster_image=tmp_path / "gone.png")
    with pytest.raises(InputFileError, match="gone.png: file not found"):
        missing.load_texture()


def test_scene_overrides():
    s = SCENE.with_overrides(desired_height_m=0.5, background_grey=0)
    assert s.desired_height_m == 0.5 and s.background_grey == 0
    assert s.T_world_desired[2, 3] == pytest.approx(0.51)
    with pytest.raises(ConfigError, match="unknown override.*height_m"):
        SCENE.with_overrides(height_m=0.5)
    with pytest.raises(ConfigError, match="background_grey"):
        SCENE.with_overrides(background_grey=-1)
    with pytest.raises(Exception, match="cannot assign"):
        SCENE.poster_z_m = 0.0  # frozen


# Texture filtering ---------------------------------------------------------------------------


def _noise(h, w, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (h, w), dtype=np.uint8)


def _box(img, k):
    h, w = img.shape[:2]
    return img.reshape(h // k, k, w // k, k, *img.shape[2:]).astype(float).mean(axis=(1, 3))


@pytest.mark.parametrize("k", [2, 4])
def test_mipmap_warp_is_the_box_filter_at_2x_and_4x(k):
    tex = _noise(256, 320)
    # image pixel x <- texels k x .. k x + k - 1 (their centre k x + (k - 1) / 2)
    H = np.array([[1 / k, 0, -(k - 1) / (2 * k)], [0, 1 / k, -(k - 1) / (2 * k)], [0, 0, 1.0]])
    size = (320 // k, 256 // k)
    rho = minification(H, np.array([[10.0, 10.0], [50.0, 30.0]]))
    np.testing.assert_allclose(rho, k)
    ref = _box(tex, k)
    mip = warp_mipmap(mip_levels(tex), H, size, 0, float(rho[0])).astype(float)
    err = np.abs(mip - ref)
    assert err.max() <= 1.5 and err.mean() < 0.6  # the levels are stored in 8 bits
    bil = cv2.warpPerspective(tex, H, size, flags=cv2.INTER_LINEAR).astype(float)
    if k == 4:  # bilinear samples 2 x 2 of the 16 texels: far from the box average
        assert np.abs(bil - ref).mean() > 10


def test_mipmap_blends_two_levels_between_powers_of_two():
    tex = _noise(256, 256, 1)
    levels = mip_levels(tex)
    s = 1 / 2.828  # rho = 2 ** 1.5
    H = np.diag([s, s, 1.0])
    rho = float(minification(H, np.array([[5.0, 5.0]]))[0])
    out = warp_mipmap(levels, H, (90, 90), 0, rho).astype(float)
    one = warp_mipmap(levels, H, (90, 90), 0, 2.0).astype(float)
    two = warp_mipmap(levels, H, (90, 90), 0, 4.0).astype(float)
    f = np.log2(rho) - 1
    assert abs(f - 0.5) < 0.01
    np.testing.assert_allclose(out, (1 - f) * one + f * two, atol=1.0)


def _fronto_pose(scene, rho):
    """A camera straight above the poster centre (the desired orientation) at minification rho."""
    K = scene.intrinsics
    tex_h, tex_w = scene.load_texture().shape[:2]
    texel = max(scene.poster_width_m / tex_w, scene.poster_height_m / tex_h)
    z = rho * texel * min(K.fx, K.fy)
    T = scene.T_world_desired.copy()
    T[:3, 3] = (0.0, 0.0, scene.poster_z_m + z)
    return T


def test_mipmap_render_matches_a_box_filtered_texture_render():
    scene = SceneConfig()
    mip = PosterRenderer(scene, texture_filter="mipmap")
    T = _fronto_pose(scene, 4.0)
    assert abs(mip.minification(T) - 4.0) < 0.05
    box4 = mip_levels(mip.texture)[2]
    ref = PosterRenderer(scene, box4).render(T)  # bilinear on the 4x box-filtered texture
    got = mip.render(T)
    err = np.abs(got.rgb.astype(float) - ref.rgb)
    assert err.mean() < 0.6 and np.percentile(err, 99) <= 3
    np.testing.assert_array_equal(got.mask, PosterRenderer(scene).render(T).mask)
    bil = PosterRenderer(scene).render(T).rgb.astype(float)
    assert np.abs(bil - ref.rgb).mean() > 2 * err.mean()
    g = mip.render(T, grey=True).image.astype(float)
    assert np.abs(g - cv2.cvtColor(got.rgb, cv2.COLOR_RGB2GRAY)).mean() < 1.0


def test_mipmap_is_bilinear_when_magnified_and_default_unchanged():
    scene = SceneConfig()
    T = _fronto_pose(scene, 0.7)
    a = PosterRenderer(scene).render(T).rgb
    np.testing.assert_array_equal(PosterRenderer(scene, texture_filter="mipmap").render(T).rgb, a)
    assert PosterRenderer(scene).texture_filter == "bilinear"
    with pytest.raises(ConfigError, match="texture_filter"):
        PosterRenderer(scene, texture_filter="anisotropic")

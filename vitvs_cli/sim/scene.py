"""The planar-poster scene: camera intrinsics, poster size and placement, desired camera pose.

World frame: the poster is centred at the origin, its textured surface in the plane
z = poster_z_m facing +z. Texture axes on that plane: texture right = world -y, texture up =
world +x, so the texture's top-left corner is at (x, y) = (+height/2, +width/2).

The desired camera looks straight down from desired_height_m above the poster centre. Its
OpenCV axes are x = world -y, y = world -x, z = world -z, so the desired image shows the
texture upright (texture right = image right, texture top = image top).

Scene files are TOML (parsed with the stdlib `tomllib`), e.g. assets/scenes/poster.toml:

    [camera]                # pinhole, pixels; (0, 0) = centre of the top-left pixel
    width = 640
    height = 480
    fx = 502.3016
    fy = 502.3016
    cx = 320.0
    cy = 240.0

    [poster]
    width_m = 0.8           # along texture right (world -y)
    height_m = 0.6          # along texture up (world +x)
    z_m = 0.01              # height of the textured surface
    image = "my.png"        # optional; relative to the scene file; default textures.poster(0)
    background_grey = 128   # 0..255, the plane around the poster

    [desired]
    height_m = 0.60         # desired camera height above the poster surface

Every section and key shown is required except poster.image; unknown sections or keys and
wrong types are errors that name the file and the key.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from numbers import Real
from pathlib import Path

import numpy as np

from ..camera import D435I_COLOR, Intrinsics
from ..errors import ConfigError, InputFileError, VitvsWarning, unknown_names
from ..io import read_toml, typed_value

#: The camera image sides (px) the simulators render, smallest and largest: scene files and
#: --resolution alike (a larger image exhausts memory in the renderer or in pybullet).
CAMERA_SIDES = (16, 4096)

#: The scene file of the paper's planar-poster benchmark (in the source tree, not the wheel).
DEFAULT_SCENE_FILE = Path(__file__).resolve().parents[2] / "assets" / "scenes" / "poster.toml"

#: Rotation R_world_cam of a camera looking straight down with the texture upright.
R_WORLD_DOWN = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

# TOML schema: section -> key -> (kind, required). kinds: "int", "float" (int accepted), "str".
_SCHEMA: dict[str, dict[str, tuple[str, bool]]] = {
    "camera": {
        k: ("int" if k in ("width", "height") else "float", True)
        for k in ("width", "height", "fx", "fy", "cx", "cy")
    },
    "poster": {
        "width_m": ("float", True),
        "height_m": ("float", True),
        "z_m": ("float", True),
        "image": ("str", False),
        "background_grey": ("int", True),
    },
    "desired": {"height_m": ("float", True)},
}

# SceneConfig field -> TOML key, to name the key in errors raised while loading a file.
_FIELD_KEYS = {
    "poster_width_m": "poster.width_m",
    "poster_height_m": "poster.height_m",
    "poster_z_m": "poster.z_m",
    "background_grey": "poster.background_grey",
    "desired_height_m": "desired.height_m",
}


@dataclass(frozen=True)
class SceneConfig:
    """Everything about the poster scene that does not change during a run.

    Defaults are the paper's benchmark (and equal assets/scenes/poster.toml).
    poster_image None means the built-in `textures.poster(0)`.
    """

    intrinsics: Intrinsics = D435I_COLOR
    poster_width_m: float = 0.8
    poster_height_m: float = 0.6
    poster_z_m: float = 0.01
    poster_image: Path | None = None
    background_grey: int = 128
    desired_height_m: float = 0.60

    def __post_init__(self) -> None:
        if not isinstance(self.intrinsics, Intrinsics):
            raise ConfigError(f"scene: intrinsics must be an Intrinsics, got {self.intrinsics!r}")
        k = self.intrinsics
        lo, hi = CAMERA_SIDES
        if not (lo <= k.width <= hi and lo <= k.height <= hi):
            raise ConfigError(
                f"scene: intrinsics: width and height must be in {lo}..{hi} px, got "
                f"{k.width}x{k.height}"
            )
        for name in ("poster_width_m", "poster_height_m", "desired_height_m"):
            v = getattr(self, name)
            if not (isinstance(v, Real) and not isinstance(v, bool) and np.isfinite(v) and v > 0):
                raise ConfigError(f"scene: {name} must be a finite number > 0, got {v!r}")
        z = self.poster_z_m
        if not (isinstance(z, Real) and not isinstance(z, bool) and np.isfinite(z)):
            raise ConfigError(f"scene: poster_z_m must be a finite number, got {z!r}")
        g = self.background_grey
        if not (isinstance(g, int | np.integer) and not isinstance(g, bool) and 0 <= g <= 255):
            raise ConfigError(f"scene: background_grey must be an integer in 0..255, got {g!r}")
        if self.poster_image is not None and not isinstance(self.poster_image, Path):
            object.__setattr__(self, "poster_image", Path(self.poster_image))

    def with_overrides(self, **kw) -> SceneConfig:
        """A copy with some fields replaced (validated); unknown names are a ConfigError."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = set(kw) - names
        if unknown:
            raise ConfigError(f"scene: {unknown_names('override', unknown, names)}")
        return dataclasses.replace(self, **kw)

    @property
    def T_world_desired(self) -> np.ndarray:  # noqa: N802 - frame-explicit pose name
        """Desired camera pose (4, 4): straight down, desired_height_m above the poster centre."""
        T = np.eye(4)
        T[:3, :3] = R_WORLD_DOWN
        T[2, 3] = self.poster_z_m + self.desired_height_m
        return T

    def poster_corners_world(self) -> np.ndarray:
        """(4, 3) world points of the texture's top-left, top-right, bottom-right, bottom-left."""
        hx, hy, z = self.poster_height_m / 2, self.poster_width_m / 2, self.poster_z_m
        return np.array([[hx, hy, z], [hx, -hy, z], [-hx, -hy, z], [-hx, hy, z]])

    def texture_to_world(self, texture_size: tuple[int, int]) -> np.ndarray:
        """(3, 3) M with world point = M @ (u, v, 1) for texture pixels (u, v).

        `texture_size` is (H, W) of the texture; the texture's outer pixel edges (u = -0.5,
        u = W - 0.5, ...) lie on the poster's edges.
        """
        h, w = texture_size
        sx, sy = self.poster_width_m / w, self.poster_height_m / h
        hx, hy = self.poster_height_m / 2, self.poster_width_m / 2
        # x = hx - (v + 0.5) sy ; y = hy - (u + 0.5) sx ; z = poster_z_m
        return np.array(
            [
                [0.0, -sy, hx - 0.5 * sy],
                [-sx, 0.0, hy - 0.5 * sx],
                [0.0, 0.0, self.poster_z_m],
            ]
        )

    def load_texture(self) -> np.ndarray:
        """The poster texture (H, W, 3) uint8 RGB: poster_image, or textures.poster(0)."""
        if self.poster_image is None:
            from ..textures import poster

            return poster(0)
        from ..io import read_image

        return read_image(self.poster_image)

    def poster_sha256(self) -> str | None:
        """SHA-256 of the poster image's decoded RGB pixels and size (None for the built-in
        poster): what a run directory compares, so that a resumed run is refused when the image
        changed and accepted when the same image lies elsewhere or was encoded anew (another
        PNG encoder writes other bytes for the same pixels)."""
        if self.poster_image is None:
            return None
        import hashlib

        rgb = np.ascontiguousarray(self.load_texture())
        h = hashlib.sha256(f"{rgb.shape} {rgb.dtype}".encode())
        h.update(rgb.tobytes())
        return h.hexdigest()

    def to_dict(self) -> dict:
        """JSON-serialisable form (for run log headers); the poster image by its path and the
        SHA-256 of its pixels."""
        return {
            "intrinsics": self.intrinsics.to_dict(),
            "poster_width_m": self.poster_width_m,
            "poster_height_m": self.poster_height_m,
            "poster_z_m": self.poster_z_m,
            "poster_image": None if self.poster_image is None else str(self.poster_image),
            "poster_image_sha256": self.poster_sha256(),
            "background_grey": self.background_grey,
            "desired_height_m": self.desired_height_m,
        }


def load_scene(path: str | Path = DEFAULT_SCENE_FILE) -> SceneConfig:
    """Read a scene TOML file (format in the module docstring) into a SceneConfig."""
    path = Path(path)
    data = read_toml(path, "a scene file")

    unknown = sorted(set(data) - set(_SCHEMA))
    if unknown:
        raise InputFileError(path, unknown_names("section", unknown, _SCHEMA))
    vals: dict[str, dict] = {}
    for section, keys in _SCHEMA.items():
        if section not in data:
            raise InputFileError(path, f"missing section [{section}]")
        table = data[section]
        if not isinstance(table, dict):
            raise InputFileError(path, f"{section}: expected a table [{section}]")
        bad = sorted(set(table) - set(keys))
        if bad:
            raise InputFileError(path, unknown_names("key", bad, keys, prefix=f"{section}."))
        vals[section] = {}
        for key, (kind, required) in keys.items():
            if key not in table:
                if required:
                    raise InputFileError(path, f"missing key {section}.{key}")
                continue
            vals[section][key] = typed_value(path, f"{section}.{key}", table[key], kind)

    image = vals["poster"].get("image")
    if image is not None and not image.strip():
        raise InputFileError(path, "poster.image: empty; leave the key out for the built-in poster")
    try:
        scene = SceneConfig(
            intrinsics=Intrinsics(**vals["camera"]),
            poster_width_m=vals["poster"]["width_m"],
            poster_height_m=vals["poster"]["height_m"],
            poster_z_m=vals["poster"]["z_m"],
            poster_image=None if image is None else (path.parent / image),
            background_grey=vals["poster"]["background_grey"],
            desired_height_m=vals["desired"]["height_m"],
        )
    except ConfigError as e:
        msg = str(e).removeprefix("scene: ").replace("intrinsics: ", "camera: ")
        for field, key in _FIELD_KEYS.items():
            msg = msg.replace(field, key)
        raise InputFileError(path, msg) from None
    if (note := scene.intrinsics.principal_point_note()) is not None:
        warnings.warn(f"{path}: camera: {note}", VitvsWarning, stacklevel=2)
    return scene

"""grasp-sim scene files: robot, table, camera, objects and trial parameters (TOML).

World frame: z up, the table surface is the plane z = 0, the robot base (panda_link0) stands on
it at robot.base_xyz_m. Object frames: see objects.py (origin at the footprint centre, z up).
Camera frame: OpenCV (x right, y down, z forward). "Looking down" camera poses use the
rotation R_WORLD_DOWN of the poster scene (camera x = world -y, y = world -x, z = world -z),
turned by a yaw about world z; the image top then points to world +x (away from the robot).

Files: assets/scenes/grasp.toml (category-level grasping) and assets/scenes/box.toml (box
lifting) show every key with its meaning. Sections:
    [task]        kind = "grasp" | "box"
    [physics]     timestep_s, gravity_mps2
    [camera]      width, height, fx, fy, cx, cy (pixels), near_m, far_m, mount_xyz_m,
                  mount_rpy_deg (the camera in the panda_hand frame)
    [robot]       base_xyz_m, base_yaw_deg, rest_joints_rad (7), finger_force_n,
                  finger_friction, joint_limit_margin_rad
    [table]       size_m (3), centre_xy_m (2), rgba (4)
    [support]     optional: size_m, centre_xy_m, rgba (a fixed base the object stands on)
    [control]     period_s, gain, alpha, max_velocity, damping, max_iterations,
                  settle_velocity, settle_window, lost_window
    [features]    input_size, beta, num_pairs
    [start]       optional: camera_xyz_m, camera_yaw_deg (without it: the desired pose)
    [placement]   optional: x_m, y_m (ranges, world), yaw_deg (range): the test instance
    [base_offset] optional: xy_m (uniform +-), yaw_deg (uniform +-): the robot base
    [grasp]       approach_m, lift_m, hold_s, success_height_m, speed_mps, settle_s
    [refine]      optional: options of the refinement stage (vitvs_cli/refine.py RefineConfig,
                  any but mode) for this scene, used with --refine other than none;
                  --refine-option overrides them key by key
    [categories.<name>]  reference, instances, trials (int or one per instance),
                  reference_xy_m, reference_yaw_deg, desired_camera_xyz_m (reference object
                  frame), desired_camera_yaw_deg, grasp_xyz_m (gripper = panda_grasptarget in
                  the reference object frame; top-down, fingers close along grasp_yaw_deg),
                  grasp_symmetry (optional, default 1: the grasp is the same after turns of
                  360/n deg of the object about the vertical; 0 = after any turn; judges
                  "wrong_rotation", see outcome.py)
Unknown sections or keys, missing keys and wrong types are errors naming the file and the key.
Each section (but [task], which is GraspScene.kind) is a typed frozen dataclass (Physics,
Camera, Robot, Box, Control, Features, Start, Placement, BaseOffset, GraspMotion).
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...camera import Intrinsics
from ...errors import ConfigError, InputFileError, VitvsWarning, unknown_names
from ...io import read_toml
from ...io import typed_value as _typed
from ..scene import CAMERA_SIDES, R_WORLD_DOWN
from .objects import get_instance

_ROOT = Path(__file__).resolve().parents[3]
#: The scene files in the source tree.
SCENE_FILES = {
    "grasp": _ROOT / "assets" / "scenes" / "grasp.toml",
    "box": _ROOT / "assets" / "scenes" / "box.toml",
}
TASKS = ("grasp", "box")

# kinds: "float" (int accepted), "int", "str", "bool", "vecN" (N numbers), "strs", "trials"
_CATEGORY_KEYS = {
    "reference": ("str", True),
    "instances": ("strs", True),
    "trials": ("trials", True),
    "reference_xy_m": ("vec2", True),
    "reference_yaw_deg": ("float", True),
    "desired_camera_xyz_m": ("vec3", True),
    "desired_camera_yaw_deg": ("float", True),
    "grasp_xyz_m": ("vec3", True),
    "grasp_yaw_deg": ("float", True),
    "grasp_symmetry": ("int", False),
}
_SCHEMA: dict[str, tuple[bool, dict[str, tuple[str, bool]]]] = {
    # section: (required, {key: (kind, required)})
    "task": (True, {"kind": ("str", True)}),
    "physics": (True, {"timestep_s": ("float", True), "gravity_mps2": ("float", True)}),
    "camera": (
        True,
        {
            "width": ("int", True),
            "height": ("int", True),
            "fx": ("float", True),
            "fy": ("float", True),
            "cx": ("float", True),
            "cy": ("float", True),
            "near_m": ("float", True),
            "far_m": ("float", True),
            "mount_xyz_m": ("vec3", True),
            "mount_rpy_deg": ("vec3", True),
        },
    ),
    "robot": (
        True,
        {
            "base_xyz_m": ("vec3", True),
            "base_yaw_deg": ("float", True),
            "rest_joints_rad": ("vec7", True),
            "finger_force_n": ("float", True),
            "finger_friction": ("float", True),
            "joint_limit_margin_rad": ("float", True),
        },
    ),
    "table": (
        True,
        {"size_m": ("vec3", True), "centre_xy_m": ("vec2", True), "rgba": ("vec4", True)},
    ),
    "support": (
        False,
        {"size_m": ("vec3", True), "centre_xy_m": ("vec2", True), "rgba": ("vec4", True)},
    ),
    "control": (
        True,
        {
            "period_s": ("float", True),
            "gain": ("float", True),
            "alpha": ("float", True),
            "max_velocity": ("float", True),
            "damping": ("float", True),
            "max_iterations": ("int", True),
            "settle_velocity": ("float", True),
            "settle_window": ("int", True),
            "lost_window": ("int", True),
        },
    ),
    "features": (
        True,
        {"input_size": ("int", True), "beta": ("int", True), "num_pairs": ("int", True)},
    ),
    "start": (False, {"camera_xyz_m": ("vec3", True), "camera_yaw_deg": ("float", True)}),
    "placement": (
        False,
        {"x_m": ("vec2", True), "y_m": ("vec2", True), "yaw_deg": ("vec2", True)},
    ),
    "base_offset": (False, {"xy_m": ("float", True), "yaw_deg": ("float", True)}),
    "grasp": (
        True,
        {
            "approach_m": ("float", True),
            "lift_m": ("float", True),
            "hold_s": ("float", True),
            "success_height_m": ("float", True),
            "speed_mps": ("float", True),
            "settle_s": ("float", True),
        },
    ),
}


# Typed sections -----------------------------------------------------------------------------
Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


class Section:
    """A typed, frozen scene section (its fields are the file's keys, see _SCHEMA).

    Read it as `scene.control.period_s`. `section["period_s"]` reads the same field: the form
    world.py, robot.py and record.py used while sections were dicts (kept for them).
    """

    def __getitem__(self, key: str):
        if key not in self.keys():
            raise KeyError(key)
        return getattr(self, key)

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Physics(Section):
    timestep_s: float
    gravity_mps2: float


@dataclass(frozen=True)
class Camera(Section):
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    near_m: float
    far_m: float
    mount_xyz_m: Vec3
    mount_rpy_deg: Vec3


@dataclass(frozen=True)
class Robot(Section):
    base_xyz_m: Vec3
    base_yaw_deg: float
    rest_joints_rad: tuple[float, ...]
    finger_force_n: float
    finger_friction: float
    joint_limit_margin_rad: float


@dataclass(frozen=True)
class Box(Section):
    """[table] and [support]: a static box (size, centre of its footprint, colour)."""

    size_m: Vec3
    centre_xy_m: Vec2
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class Control(Section):
    period_s: float
    gain: float
    alpha: float
    max_velocity: float
    damping: float
    max_iterations: int
    settle_velocity: float
    settle_window: int
    lost_window: int


@dataclass(frozen=True)
class Features(Section):
    input_size: int
    beta: int
    num_pairs: int


@dataclass(frozen=True)
class Start(Section):
    camera_xyz_m: Vec3
    camera_yaw_deg: float


@dataclass(frozen=True)
class Placement(Section):
    x_m: Vec2
    y_m: Vec2
    yaw_deg: Vec2


@dataclass(frozen=True)
class BaseOffset(Section):
    xy_m: float
    yaw_deg: float


@dataclass(frozen=True)
class GraspMotion(Section):
    approach_m: float
    lift_m: float
    hold_s: float
    success_height_m: float
    speed_mps: float
    settle_s: float


#: The class of each typed section ([task] is GraspScene.kind).
SECTION_TYPES: dict[str, type[Section]] = {
    "physics": Physics,
    "camera": Camera,
    "robot": Robot,
    "table": Box,
    "support": Box,
    "control": Control,
    "features": Features,
    "start": Start,
    "placement": Placement,
    "base_offset": BaseOffset,
    "grasp": GraspMotion,
}


def looking_down(xyz, yaw_deg: float) -> np.ndarray:
    """T_world_cam (4, 4) of a camera at xyz looking straight down, turned by yaw about z."""
    a = np.deg2rad(yaw_deg)
    c, s = np.cos(a), np.sin(a)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_WORLD_DOWN
    T[:3, 3] = xyz
    return T


def planar_pose(x: float, y: float, yaw_deg: float, z: float = 0.0) -> np.ndarray:
    """T_world_obj of an object standing upright at (x, y, z) with a yaw about z."""
    a = np.deg2rad(yaw_deg)
    c, s = np.cos(a), np.sin(a)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    T[:3, 3] = (x, y, z)
    return T


def top_down_grasp(xyz, yaw_deg: float) -> np.ndarray:
    """T_obj_gripper: gripper z (approach) pointing down, fingers closing along yaw_deg."""
    a = np.deg2rad(yaw_deg)
    y_axis = np.array([np.cos(a), np.sin(a), 0.0])
    z_axis = np.array([0.0, 0.0, -1.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([np.cross(y_axis, z_axis), y_axis, z_axis])
    T[:3, 3] = xyz
    return T


#: Trials per instance at most (trial ids are MAX_REPEATS * instance number + repeat).
MAX_REPEATS = 1000
#: Largest grasp symmetry (equivalent grasp turns) taken: one per degree.
MAX_SYMMETRY = 360


@dataclass(frozen=True)
class Category:
    name: str
    reference: str
    instances: tuple[str, ...]
    trials: tuple[int, ...]
    reference_xy_m: tuple[float, float]
    reference_yaw_deg: float
    desired_camera_xyz_m: tuple[float, float, float]
    desired_camera_yaw_deg: float
    grasp_xyz_m: tuple[float, float, float]
    grasp_yaw_deg: float
    grasp_symmetry: int = 1

    def __post_init__(self) -> None:
        if not 0 <= self.grasp_symmetry <= MAX_SYMMETRY:
            raise ConfigError(
                f"categories.{self.name}.grasp_symmetry: must be in 0..{MAX_SYMMETRY} "
                f"(0 = any turn), got {self.grasp_symmetry}"
            )
        seen = set()
        for n in self.instances:
            if n in seen:  # the same trial ids twice: one trial counted two times
                raise ConfigError(f"categories.{self.name}.instances: {n!r} is listed twice")
            seen.add(n)
        for n in (self.reference, *self.instances):
            inst = get_instance(n)
            if inst.category != self.name:
                raise ConfigError(
                    f"categories.{self.name}: {n!r} is a {inst.category}, not a {self.name}"
                )
        if len(self.trials) != len(self.instances):
            raise ConfigError(
                f"categories.{self.name}.trials: {len(self.trials)} counts for "
                f"{len(self.instances)} instances"
            )
        if any(t < 0 for t in self.trials):
            raise ConfigError(f"categories.{self.name}.trials: counts must be >= 0")
        if any(t > MAX_REPEATS for t in self.trials):
            raise ConfigError(
                f"categories.{self.name}.trials: at most {MAX_REPEATS} per instance, "
                f"got {max(self.trials)}"
            )

    def T_obj_cam_desired(self) -> np.ndarray:  # noqa: N802
        """The desired camera in the reference object's frame."""
        return looking_down(self.desired_camera_xyz_m, self.desired_camera_yaw_deg)

    def T_obj_grasp(self) -> np.ndarray:  # noqa: N802
        return top_down_grasp(self.grasp_xyz_m, self.grasp_yaw_deg)


@dataclass(frozen=True)
class GraspScene:
    """A resolved scene file: one typed, frozen Section per file section (fields named as the
    file's keys, see above), e.g. scene.control.period_s."""

    kind: str
    physics: Physics
    camera: Camera
    robot: Robot
    table: Box
    support: Box | None
    control: Control
    features: Features
    start: Start | None
    placement: Placement | None
    base_offset: BaseOffset | None
    grasp: GraspMotion
    categories: tuple[Category, ...]
    refine: dict = dataclasses.field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        if self.kind not in TASKS:
            raise ConfigError(f"task.kind: expected grasp or box, got {self.kind!r}")
        for name, cls in SECTION_TYPES.items():
            v = getattr(self, name)
            if v is not None and not isinstance(v, cls):
                raise ConfigError(f"{name}: expected a {cls.__name__} section, got {v!r}")
        self.intrinsics  # noqa: B018 - validates
        for sec, keys in (
            ("physics", ("timestep_s",)),
            ("camera", ("near_m", "far_m")),
            ("control", ("period_s", "gain", "max_velocity", "settle_velocity")),
            ("grasp", ("lift_m", "speed_mps", "success_height_m")),
        ):
            for k in keys:
                v = getattr(getattr(self, sec), k)
                if not v > 0:
                    raise ConfigError(f"{sec}.{k}: must be > 0, got {v!r}")
        self._check_features()
        self._check_geometry()
        if not self.camera.far_m > self.camera.near_m:
            raise ConfigError("camera.far_m: must be larger than camera.near_m")
        if not 0 < self.control.alpha <= 1:
            raise ConfigError(f"control.alpha: must be in (0, 1], got {self.control.alpha!r}")
        for k in ("max_iterations", "settle_window", "lost_window"):
            if getattr(self.control, k) < 1:
                raise ConfigError(f"control.{k}: must be >= 1, got {getattr(self.control, k)!r}")
        period, dt = self.control.period_s, self.physics.timestep_s
        if abs(period / dt - round(period / dt)) > 1e-6 or round(period / dt) < 1:
            raise ConfigError(
                f"control.period_s: must be a whole number of physics.timestep_s "
                f"({period} / {dt} is not)"
            )
        if not self.categories:
            raise ConfigError("categories: at least one [categories.<name>] table is needed")
        if self.kind == "grasp" and self.placement is None:
            raise ConfigError("placement: a grasp scene needs a [placement] section")
        if self.kind == "box" and self.base_offset is None:
            raise ConfigError("base_offset: a box scene needs a [base_offset] section")
        check_refine_options(self.refine)

    def _check_geometry(self) -> None:
        """Sizes, ranges and colours, named by the file's keys."""
        lo, hi = CAMERA_SIDES
        for k in ("width", "height"):
            v = getattr(self.camera, k)
            if not lo <= v <= hi:
                raise ConfigError(f"camera.{k}: must be in {lo}..{hi} px, got {v}")
        for name in ("table", "support"):
            box = getattr(self, name)
            if box is None:
                continue
            if not all(v > 0 for v in box.size_m):
                raise ConfigError(f"{name}.size_m: every size must be > 0, got {list(box.size_m)}")
            if not all(0 <= v <= 1 for v in box.rgba):
                raise ConfigError(f"{name}.rgba: values must be in 0..1, got {list(box.rgba)}")
        if self.placement is not None:
            for k in ("x_m", "y_m", "yaw_deg"):
                low, high = getattr(self.placement, k)
                if not low <= high:
                    raise ConfigError(
                        f"placement.{k}: [low, high] with low <= high, got [{low}, {high}]"
                    )
        if self.base_offset is not None:
            for k in ("xy_m", "yaw_deg"):
                v = getattr(self.base_offset, k)
                if not v >= 0:
                    raise ConfigError(f"base_offset.{k}: a range, must be >= 0, got {v}")
        for k in ("approach_m", "hold_s", "settle_s"):
            v = getattr(self.grasp, k)
            if not v >= 0:
                raise ConfigError(f"grasp.{k}: must be >= 0, got {v}")
        if not self.robot.finger_force_n > 0:
            raise ConfigError(f"robot.finger_force_n: must be > 0, got {self.robot.finger_force_n}")

    def _check_features(self) -> None:
        """[features] as the controller will check it, named by the file's keys
        ("features.num_pairs: must be ...")."""
        from ...features.base import check_input_size
        from ...features.binning import check_beta
        from ...matching import MatchConfig

        f = self.features
        checks = {
            "input_size": check_input_size,
            "beta": check_beta,
            "num_pairs": lambda n: MatchConfig(num_pairs=n),
        }
        for key, check in checks.items():
            try:
                check(getattr(f, key))
            except ConfigError as e:
                msg = str(e).removeprefix(f"{key} ")
                raise ConfigError(f"features.{key}: {msg}") from None

    @property
    def intrinsics(self) -> Intrinsics:
        c = self.camera
        return Intrinsics(c.fx, c.fy, c.cx, c.cy, c.width, c.height)

    @property
    def substeps(self) -> int:
        return int(round(self.control.period_s / self.physics.timestep_s))

    @property
    def T_hand_cam(self) -> np.ndarray:  # noqa: N802
        from scipy.spatial.transform import Rotation

        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("xyz", self.camera.mount_rpy_deg, degrees=True).as_matrix()
        T[:3, 3] = self.camera.mount_xyz_m
        return T

    @property
    def T_world_base(self) -> np.ndarray:  # noqa: N802
        x, y, z = self.robot.base_xyz_m
        return planar_pose(x, y, self.robot.base_yaw_deg, z)

    def category(self, name: str) -> Category:
        for c in self.categories:
            if c.name == name:
                return c
        known = ", ".join(c.name for c in self.categories)
        raise ConfigError(f"unknown category {name!r}; this scene has {known}")

    def support_top_z(self) -> float:
        return 0.0 if self.support is None else float(self.support.size_m[2])

    def with_resolution(self, width: int, height: int) -> GraspScene:
        """The same camera (same field of view) at another image size."""
        K = self.intrinsics.scaled(width, height)
        cam = dataclasses.replace(
            self.camera, width=width, height=height, fx=K.fx, fy=K.fy, cx=K.cx, cy=K.cy
        )
        return dataclasses.replace(self, camera=cam)

    def with_overrides(self, section: str, **kw) -> GraspScene:
        """A copy with keys of one section replaced (validated like the file)."""
        cur = getattr(self, section, None) if section in SECTION_TYPES else None
        if not isinstance(cur, Section):
            raise ConfigError(f"scene: no section {section!r} to override")
        bad = sorted(set(kw) - set(cur.keys()))
        if bad:
            msg = unknown_names("key", bad, cur.keys(), prefix=f"{section}.")
            raise ConfigError(f"scene: {msg}")
        return dataclasses.replace(self, **{section: dataclasses.replace(cur, **kw)})

    def with_trials(self, n: int) -> GraspScene:
        """Every instance of every category with n trials."""
        if not 0 <= n <= MAX_REPEATS:
            raise ConfigError(f"--trials must be in 0..{MAX_REPEATS} (per instance), got {n}")
        cats = tuple(
            dataclasses.replace(c, trials=tuple(n for _ in c.instances)) for c in self.categories
        )
        return dataclasses.replace(self, categories=cats)

    def select(self, categories=None, instances=None) -> GraspScene:
        """Only these categories and/or instances (names); unknown names are errors."""
        cats = self.categories
        if categories:
            known = {c.name for c in cats}
            bad = sorted(set(categories) - known)
            if bad:
                raise ConfigError(
                    f"unknown categories {', '.join(bad)}; known: {', '.join(sorted(known))}"
                )
            cats = tuple(c for c in cats if c.name in categories)
        if instances:
            known = {i for c in cats for i in c.instances}
            bad = sorted(set(instances) - known)
            if bad:
                raise ConfigError(
                    f"unknown instances {', '.join(bad)}; known: {', '.join(sorted(known))}"
                )
            out = []
            for c in cats:
                keep = [
                    (i, t) for i, t in zip(c.instances, c.trials, strict=True) if i in instances
                ]
                if keep:
                    out.append(
                        dataclasses.replace(
                            c, instances=tuple(i for i, _ in keep), trials=tuple(t for _, t in keep)
                        )
                    )
            cats = tuple(out)
        return dataclasses.replace(self, categories=cats)

    def to_dict(self) -> dict:
        """For config.json. Without [refine]: its options are recorded where they apply, in
        the controller's refine_options (a --refine none run does not depend on them)."""
        d = dataclasses.asdict(self)
        del d["refine"]
        d["categories"] = [dataclasses.asdict(c) for c in self.categories]
        return d


def check_refine_options(options: dict) -> None:
    """A [refine] section: RefineConfig options but the mode, valid together (ConfigError
    naming the key otherwise)."""
    from ...refine import RefineConfig

    if not isinstance(options, dict):
        raise ConfigError(f"refine: expected a table [refine], got {options!r}")
    if "mode" in options:
        raise ConfigError("refine.mode: the mode is --refine MODE, not a scene setting")
    names = RefineConfig.option_names() - {"mode"}
    unknown = set(options) - names
    if unknown:
        raise ConfigError(unknown_names("key", unknown, names, prefix="refine."))
    try:
        RefineConfig.from_dict(options)
    except ConfigError as e:
        raise ConfigError(f"[refine] {str(e).removeprefix('refine: ')}") from None


# Reading ------------------------------------------------------------------------------------
def _table(path: Path, name: str, table, keys: dict) -> dict:
    if not isinstance(table, dict):
        raise InputFileError(path, f"{name}: expected a table [{name}]")
    bad = sorted(set(table) - set(keys))
    if bad:
        raise InputFileError(path, unknown_names("key", bad, keys, prefix=f"{name}."))
    out = {}
    for key, (kind, required) in keys.items():
        if key not in table:
            if required:
                raise InputFileError(path, f"missing key {name}.{key}")
            continue
        out[key] = _typed(path, f"{name}.{key}", table[key], kind)
    return out


def load_grasp_scene(path: str | Path) -> GraspScene:
    """Read a grasp-sim scene file (format in the module docstring)."""
    path = Path(path)
    data = read_toml(path, "a scene file")
    unknown = sorted(set(data) - set(_SCHEMA) - {"categories", "refine"})
    if unknown:
        known = [*_SCHEMA, "categories", "refine"]
        raise InputFileError(path, unknown_names("section", unknown, known))
    vals: dict[str, dict | None] = {}  # [task] stays a dict; the others become Sections
    for section, (required, keys) in _SCHEMA.items():
        if section not in data:
            if required:
                raise InputFileError(path, f"missing section [{section}]")
            vals[section] = None
            continue
        vals[section] = _table(path, section, data[section], keys)
    cats_raw = data.get("categories")
    if not isinstance(cats_raw, dict) or not cats_raw:
        raise InputFileError(path, "missing section [categories.<name>] (at least one category)")
    try:
        cats = []
        for name, table in cats_raw.items():
            c = _table(path, f"categories.{name}", table, _CATEGORY_KEYS)
            trials = c["trials"]
            if isinstance(trials, int):
                trials = tuple(trials for _ in c["instances"])
            cats.append(Category(name=name, **{**c, "trials": trials}))
        secs = {k: None if vals[k] is None else cls(**vals[k]) for k, cls in SECTION_TYPES.items()}
        scene = GraspScene(
            kind=vals["task"]["kind"],
            **secs,
            categories=tuple(cats),
            refine=_refine_table(path, data.get("refine", {})),
            source=str(path),
        )
    except ConfigError as e:
        msg = str(e)
        if msg.startswith("intrinsics: "):
            msg = "camera: " + msg.removeprefix("intrinsics: ")
        raise InputFileError(path, msg) from None
    if (note := scene.intrinsics.principal_point_note()) is not None:
        warnings.warn(f"{path}: camera: {note}", VitvsWarning, stacklevel=2)
    return scene


def _refine_table(path: Path, table) -> dict:
    if not isinstance(table, dict):
        raise InputFileError(
            path, f"refine: expected a table [refine] of options, got {type(table).__name__}"
        )
    return dict(table)


def default_scene(task: str) -> GraspScene:
    if task not in SCENE_FILES:
        raise ConfigError(f"--task must be grasp or box, got {task!r}")
    return load_grasp_scene(SCENE_FILES[task])

"""Every option of vitvs in one place: frozen, typed dataclasses, cheap to import.

    ViTVSConfig   the controller (features, matching, control law); the paper's defaults but
                  the refinement, the fine roll and the rotation score
    DvsConfig     the photometric baseline (vitvs_cli.controllers.dvs)
    ServoConfig   a servo-sim batch: the method, a nested ViTVSConfig, loop and stop rules
    GraspConfig   a grasp-sim batch: a nested ViTVSConfig (from the scene file), masks, renderer

The CLI takes its defaults from these classes. A nested section (`controller`) may also be
given flat: ServoConfig(alpha=0.5) is ServoConfig(controller=ViTVSConfig(alpha=0.5)), and
to_dict() writes its options flat beside the outer ones (config.json's "servo" section).
Validation that needs the feature code imports it when a config is built, not here.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from numbers import Real
from typing import ClassVar, Self

import numpy as np

from .errors import ConfigError, unknown_names

#: servo-sim methods: the ViT-VS controller, three classical sparse baselines, photometric
#: VS and ideal position-based VS (true poses).
METHODS = ("vitvs", "sift", "orb", "akaze", "dvs", "pbvs")
SPARSE_METHODS = ("sift", "orb", "akaze")
MASK_MODES = ("depth", "segmentation", "none")
INTERACTIONS = ("desired", "current", "mean")
#: rotate/--angles bound: each candidate angle costs a rotated image, its features and (with
#: --rrd) its recording; 360 = every degree.
MAX_ROTATION_ANGLES = 360
#: The refine mode of a dense backbone unless told (README, "Refinement below the patch grid":
#: `local` won the 100-pose servo-sim comparison of every mode and the grasp-sim one; "none" is
#: the paper's method).
DEFAULT_REFINE = "local"
#: The rotation score unless told (README, the rotation-score rows under "Measured here"):
#: `geometric`, from 2026-12-21.
#: On the poster benchmark it converged more runs than the paper's score in all six conditions
#: measured (dense-sift, the default refinement, 100 poses each) and chose fewer wrong quarter
#: turns both ways (commands/bench_rotation.py). "paper" (PAPER_ROTATION_SCORE) is the authors'
#: mean similarity: the paper's method, which table1.sh and refine_rows.sh name.
DEFAULT_ROTATION_SCORE = "geometric"
PAPER_ROTATION_SCORE = "paper"
#: grasp-sim's rotation score unless told: the paper's. Measured on its masked start views
#: (README, rotation under Benchmarks): 18 wrong quarter turns of 60 against geometric's 29 (a
#: masked object of a few patches leaves too few pairs for the similarity fit).
GRASP_ROTATION_SCORE = "paper"


#: Controller options added after run records were kept (assets/measured), with the value
#: that reproduces what the code did before: a config.json written before an option existed
#: ran with it, so resuming that directory, or reporting it beside one that records the
#: option, reads it so (runs.with_added_options), whatever the option's default is now
#: (rotation_fine became the default later). Every new option belongs here.
ADDED_OPTIONS: dict[str, object] = {"rotation_fine": False}


class StrictConfig:
    """Mixin for frozen dataclasses: to_dict, a from_dict that rejects unknown keys, replace.

    `config_name` names the configuration in error messages ("controller: unknown option(s) x").
    `sections` names nested StrictConfig fields whose options are accepted and written flat.
    """

    config_name: ClassVar[str] = "config"
    sections: ClassVar[tuple[str, ...]] = ()

    def __new__(cls, *args, **kwargs):
        # a misspelt keyword gets the same message as from_dict and replace give it ("did you
        # mean gain?"), not the bare TypeError of the generated __init__
        if kwargs:
            names = cls.option_names()
            unknown = set(kwargs) - names
            if unknown:
                raise ConfigError(f"{cls.config_name}: {unknown_names('option', unknown, names)}")
        return super().__new__(cls)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for name in self.sections:
            d.update(d.pop(name))
        return d

    @classmethod
    def option_names(cls) -> set[str]:
        """Every key from_dict accepts (the options of nested sections included)."""
        names = {f.name for f in dataclasses.fields(cls)}
        for f in dataclasses.fields(cls):
            if f.name in cls.sections:
                names |= f.default_factory.option_names()
        return names

    @classmethod
    def from_dict(cls, d: dict) -> Self:
        names = cls.option_names()
        unknown = set(d) - names
        if unknown:
            raise ConfigError(f"{cls.config_name}: {unknown_names('option', unknown, names)}")
        return cls(**d)

    def replace(self, **changes) -> Self:
        return self.from_dict({**self.to_dict(), **changes})


def flat_sections(cls):
    """Class decorator (after @dataclass): the constructor also takes the options of the
    nested `sections` flat and builds those sections from their defaults. A section is a
    field with default_factory=its class (built when needed: validating it imports torch)."""
    init = cls.__init__
    own = {f.name for f in dataclasses.fields(cls)}
    nested = {f.name: f.default_factory for f in dataclasses.fields(cls) if f.name in cls.sections}

    def __init__(self, **kw):  # noqa: N807 - replaces the dataclass __init__
        for name, section in nested.items():
            base = kw.pop(name, None)
            if base is None:
                base = section()
            elif isinstance(base, dict):
                base = section.from_dict(base)
            if not isinstance(base, section):
                raise ConfigError(
                    f"{cls.config_name}: {name} must be a {section.__name__}, got "
                    f"{type(base).__name__}"
                )
            names = {f.name for f in dataclasses.fields(base)}
            flat = {k: kw.pop(k) for k in list(kw) if k in names and k not in own}
            kw[name] = base.replace(**flat) if flat else base
        init(self, **kw)

    __init__.__doc__ = init.__doc__
    cls.__init__ = __init__
    return cls


def check_number(
    owner: str,
    name: str,
    value,
    lo: float,
    hi: float = math.inf,
    lo_open: bool = False,
    hi_open: bool = False,
) -> None:
    """ConfigError "<owner>: <name> must be a number >= lo [and <= hi], got v" unless value is a
    real number (not a bool, not NaN) in the range (lo_open / hi_open: strict bounds)."""
    ok = isinstance(value, Real) and not isinstance(value, bool) and not math.isnan(value)
    if ok:
        ok = (value > lo if lo_open else value >= lo) and (value < hi if hi_open else value <= hi)
    if not ok:
        lo_s = f"> {lo:g}" if lo_open else f">= {lo:g}"
        hi_s = "" if hi == math.inf else f" and {'<' if hi_open else '<='} {hi:g}"
        raise ConfigError(f"{owner}: {name} must be a number {lo_s}{hi_s}, got {value!r}")


def check_integer(owner: str, name: str, value, lo: int, hi: int | None = None) -> None:
    """ConfigError "<owner>: <name> must be an integer >= lo (or lo..hi), got v" unless value is
    an integer (not a bool) in the range."""
    ok = isinstance(value, int | np.integer) and not isinstance(value, bool) and value >= lo
    if ok and hi is not None:
        ok = value <= hi
    if not ok:
        rng = f"{lo}..{hi}" if hi is not None else f">= {lo}"
        raise ConfigError(f"{owner}: {name} must be an integer {rng}, got {value!r}")


def check_seed(seed, name: str = "seed") -> int:
    """A seed of numpy's generator: an integer in 0..2**32 - 1 (returned), else ConfigError."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ConfigError(f"{name} must be an integer, got {seed!r}")
    if not 0 <= seed < 2**32:
        raise ConfigError(f"{name} must be in 0..{2**32 - 1}, got {seed}")
    return int(seed)


def is_finite_number(x) -> bool:
    """A real number (Python's or numpy's, not a bool), neither NaN nor infinite."""
    if isinstance(x, bool) or not isinstance(x, Real | np.integer | np.floating):
        return False
    try:
        return math.isfinite(float(x))  # a Fraction too; an int too large for a float is not
    except (OverflowError, TypeError, ValueError):
        return False


def finite_or_none(x) -> float | None:
    """float(x) where it is finite, None for None, NaN and inf (how records store them)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _positive(x) -> bool:
    return is_finite_number(x) and x > 0


# The controller -----------------------------------------------------------------------------
@dataclass(frozen=True)
class ViTVSConfig(StrictConfig):
    """Everything that changes what the ViT-VS controller does. Defaults are the paper's, but
    for the refinement below the patch grid (`local`) and the fine roll, both on a dense
    backbone, and the rotation score (`geometric`) (refine="none", rotation_fine=False,
    rotation_score="paper" is the paper's method)."""

    config_name = "controller"

    backbone: str = "dinov2_vits14"
    input_size: int = 308
    beta: int = 1
    layer: int = 11
    facet: str = "token"
    stride: int = 14
    weights: str | None = None
    device: str = "cpu"
    num_pairs: int = 24
    cutoff: float = 1.0
    seed: int = 0
    gain: float = 0.03
    alpha: float = 0.8
    max_velocity: float = 1.0
    rotation_angles: int = 4
    # the authors' benchmark options (ServoConfig protocol "authors" sets them; see ibvs.py and
    # features/sparse.py): EMA start "zero"|"first", pixel rounding, depth for unknown pixels
    # (None: drop the point), sparse feature budget "opencv"|"authors"
    ema_start: str = "zero"
    round_pixels: bool = False
    unknown_depth_m: float | None = None
    features: str = "opencv"
    # Rotation compensation (vitvs_cli/rotation.py, issue 16): the score, the margin rule's
    # relative margin (None: the score's rotation.DEFAULT_MARGIN), K of the paper score (48, as
    # the authors' benchmark scores; 0 = num_pairs) and whether quarter turns keep the image
    # size (None: the score's rotation.DEFAULT_KEEP_SIZE, measured by bench_rotation.py). The
    # score None: DEFAULT_ROTATION_SCORE (score_name says which; grasp-sim: GRASP_ROTATION_SCORE).
    rotation_score: str | None = None
    rotation_margin: float | None = None
    rotation_pairs: int = 48
    rotation_keep_size: bool | None = None
    # The fine roll (rotation.RotationConfig.fine): after the quarter turn, roll by the
    # residual a similarity fit of the winner's pairs finds (up to 45 deg). An extension beyond
    # the paper (it rolls by quarter turns only; its method is refine="none" with
    # rotation_fine=False and rotation_score="paper"). None: the backbone's default
    # (default_rotation_fine; fine_roll says which), on for a dense backbone from 2026-12-20
    # (README, "The fine roll").
    rotation_fine: bool | None = None
    # The simulators' re-check of the roll once the feature error stops falling (issue 16;
    # rotation.RecheckConfig): "off", "margin" (only when the initial margin rule fired) or
    # "always"; the plateau window (steps) and relative drop, the floor (relative to the first
    # feature error) below which a run counts as converging, and re-checks per run. Off by
    # default; an extension beyond the paper (the authors compensate once, before servoing).
    rotation_recheck: str = "off"
    rotation_recheck_window: int = 30
    rotation_recheck_drop: float = 0.05
    rotation_recheck_floor: float = 0.25
    rotation_recheck_max: int = 1
    # Coarse-to-fine refinement (vitvs_cli/refine.py, issue 11): the mode (None: the default,
    # DEFAULT_REFINE on a dense backbone and "none" on a sparse one; refine_mode says which;
    # "none" is the paper's method), and any other RefineConfig option by name (e.g.
    # {"engage_below": 2.0, "local_method": "lk"}).
    refine: str | None = None
    refine_options: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        from .features import check_backbone_name
        from .features.base import check_input_size
        from .features.binning import check_beta
        from .rotation import candidate_angles

        check_backbone_name(self.backbone)
        check_input_size(self.input_size)
        check_beta(self.beta)
        if not self.is_sparse:
            from .features.dinov2 import check_stride

            check_stride(self.stride)
        candidate_angles(self.rotation_angles)
        if isinstance(self.rotation_angles, int) and self.rotation_angles > MAX_ROTATION_ANGLES:
            raise ConfigError(
                f"number of rotation angles: at most {MAX_ROTATION_ANGLES} (every degree), "
                f"got {self.rotation_angles}"
            )
        check_seed(self.seed)
        self.match  # noqa: B018 - validates
        self.ibvs  # noqa: B018 - validates
        object.__setattr__(self, "num_pairs", self.match.num_pairs)  # a numpy integer: int
        _check_authors_options(self.ema_start, self.features)
        p = self.rotation_pairs
        if isinstance(p, bool) or not isinstance(p, int | np.integer) or p < 0:
            raise ConfigError(f"rotation_pairs must be an integer >= 0 (0 = num_pairs), got {p!r}")
        object.__setattr__(self, "rotation_pairs", int(p))
        if self.rotation_keep_size is not None and not isinstance(self.rotation_keep_size, bool):
            raise ConfigError(
                f"rotation_keep_size must be true or false, got {self.rotation_keep_size!r}"
            )
        if self.rotation_fine is not None and not isinstance(self.rotation_fine, bool):
            raise ConfigError(f"rotation_fine must be true or false, got {self.rotation_fine!r}")
        self.rotation  # noqa: B018 - validates score and margin
        self.recheck  # noqa: B018 - validates the re-check options
        if not isinstance(self.refine_options, dict):
            raise ConfigError(
                f"refine_options must be a mapping of refine options, got "
                f"{type(self.refine_options).__name__}"
            )
        if "mode" in self.refine_options:
            raise ConfigError("refine_options: give the mode as refine, not refine_options.mode")
        object.__setattr__(self, "refine_options", dict(self.refine_options))  # a private copy
        if self.refine_config.mode != "none" and self.is_sparse:  # given, not the default
            raise ConfigError(
                f"refine {self.refine!r} needs a dense backbone (DINOv2, dense-sift); the "
                f"sparse baseline {self.backbone} has no patch grid to refine"
            )

    @property
    def rotation(self):
        """The rotation-compensation options (a rotation.RotationConfig)."""
        from .rotation import RotationConfig

        return RotationConfig(
            score=self.score_name,
            angles=self.rotation_angles,
            scoring_pairs=self.rotation_pairs or self.num_pairs,
            margin=self.rotation_margin,
            keep_size=self.rotation_keep_size,
            seed=self.seed,
            fine=self.fine_roll,
        )

    @property
    def recheck(self):
        """The simulators' re-check options (a rotation.RecheckConfig)."""
        from .rotation import RecheckConfig

        return RecheckConfig(
            mode=self.rotation_recheck,
            window=self.rotation_recheck_window,
            min_drop=self.rotation_recheck_drop,
            floor=self.rotation_recheck_floor,
            max_rechecks=self.rotation_recheck_max,
        )

    @property
    def refine_config(self):
        """The refinement options (a refine.RefineConfig)."""
        from .refine import RefineConfig

        return RefineConfig.from_dict({**self.refine_options, "mode": self.refine_mode})

    @property
    def refine_mode(self) -> str:
        """The refine mode that runs: `refine`, or for None the backbone's default."""
        return self.refine if self.refine is not None else default_refine(self.backbone)

    @property
    def fine_roll(self) -> bool:
        """Whether the fine roll runs: `rotation_fine`, or for None the backbone's default."""
        if self.rotation_fine is not None:
            return self.rotation_fine
        return default_rotation_fine(self.backbone)

    @property
    def score_name(self) -> str:
        """The rotation score that runs: `rotation_score`, or for None DEFAULT_ROTATION_SCORE."""
        return self.rotation_score if self.rotation_score is not None else DEFAULT_ROTATION_SCORE

    def resolved(self) -> Self:
        """This configuration with the refine mode, the fine roll and the rotation score spelled
        out (for config.json)."""
        if None not in (self.refine, self.rotation_fine, self.rotation_score):
            return self
        return self.replace(
            refine=self.refine_mode, rotation_fine=self.fine_roll, rotation_score=self.score_name
        )

    @property
    def match(self):
        """The matching options (a matching.MatchConfig)."""
        from .matching import MatchConfig

        return MatchConfig(num_pairs=self.num_pairs, cutoff=self.cutoff)

    @property
    def ibvs(self):
        """The control-law options (an ibvs.IbvsConfig)."""
        from .ibvs import IbvsConfig

        return IbvsConfig(
            gain=self.gain,
            alpha=self.alpha,
            max_velocity=self.max_velocity,
            round_pixels=self.round_pixels,
            unknown_depth_m=self.unknown_depth_m,
        )

    @property
    def is_sparse(self) -> bool:
        return self.backbone in SPARSE_METHODS


def default_refine(backbone: str) -> str:
    """The refine mode a controller on `backbone` runs unless told: DEFAULT_REFINE on a dense
    backbone, "none" on a sparse baseline (it has no patch grid to refine)."""
    return "none" if backbone in SPARSE_METHODS else DEFAULT_REFINE


#: grasp-sim's fine roll unless told: off. Measured (README, "The fine roll"): on the three
#: reference instances it grasped 22 of 30 against 21, but ended farther from the goal (camera
#: median 9.7 against 2.6 mm): starting nearer the goal's roll, the coarse servo settles
#: sooner, on some trials at a fixed point the local refinement cannot reach (a settle rule
#: waiting for the refinement was tried and did not help, README).
GRASP_ROTATION_FINE = False


def default_rotation_fine(backbone: str) -> bool:
    """Whether a controller on `backbone` runs the fine roll unless told: on a dense backbone
    (measured there: README, "The fine roll"), not on a sparse baseline (not measured)."""
    return backbone not in SPARSE_METHODS


def _check_authors_options(ema_start, features) -> None:
    from .features.sparse import FEATURE_PRESETS
    from .ibvs import EMA_STARTS

    if ema_start not in EMA_STARTS:
        raise ConfigError(f"controller: ema_start must be one of {EMA_STARTS}, got {ema_start!r}")
    if features not in FEATURE_PRESETS:
        raise ConfigError(
            f"controller: features must be one of {FEATURE_PRESETS}, got {features!r}"
        )


@dataclass(frozen=True)
class DvsConfig(StrictConfig):
    """Photometric VS options. Defaults tuned on the poster scene (assets/scenes/poster.toml).

    gain: lambda of the control law (per control period; the simulators apply the twist for
        dt = 1). mu: Levenberg-Marquardt damping (0 = Gauss-Newton).
    scale: image downscale factor in (0, 1]; 0.125 turns 640x480 into 80x60.
    blur_sigma: Gaussian blur (pixels of the DOWNSCALED image) before the gradients; 0 = none.
    border: pixels dropped at each image edge of the downscaled image (>= 1).
    interaction: "desired", "current" or "mean" (see vitvs_cli/controllers/dvs.py).
    alpha: EMA weight of the new velocity. max_velocity: clamp (m/s, rad/s).

    How the defaults were chosen (poster scene, 16 random offset directions per size, success
    = < 1 mm and < 0.05 deg within 250 steps): every setting converges from 5 cm + 5 deg;
    from 10 cm + 10 deg, 80x60 with blur 2 converges 11/16 against 7/16 for 160x120 with
    blur 1, and from 15 cm + 10 deg 10/16 against 5/16. At 80x60, "desired" also reaches
    further than "mean" (8/16, 5/16) and "current" (9/16, 5/16), which rebuild L each step.
    gain 1 reaches 1 mm in ~20 steps from 5 cm; gain 2 halves that with the same reach but
    less margin (with alpha 0.8 the linearised loop is stable for 0 < gain < 3). mu 0.1 made
    convergence ~6x slower; max_velocity 0.02-0.05 did not widen the basin.
    """

    config_name = "dvs"

    gain: float = 1.0
    mu: float = 0.01
    scale: float = 0.125
    blur_sigma: float = 2.0
    border: int = 2
    interaction: str = "desired"
    alpha: float = 0.8
    max_velocity: float = 1.0

    def __post_init__(self) -> None:
        if not _positive(self.gain):
            raise ConfigError(f"dvs: gain (lambda) must be a number > 0, got {self.gain!r}")
        if not (is_finite_number(self.mu) and self.mu >= 0):
            raise ConfigError(f"dvs: mu must be a number >= 0, got {self.mu!r}")
        if not (is_finite_number(self.scale) and 0 < self.scale <= 1):
            raise ConfigError(f"dvs: scale must be in (0, 1], got {self.scale!r}")
        if not (is_finite_number(self.blur_sigma) and self.blur_sigma >= 0):
            raise ConfigError(f"dvs: blur_sigma must be a number >= 0, got {self.blur_sigma!r}")
        b = self.border
        if isinstance(b, bool) or not isinstance(b, int | np.integer) or b < 1:
            raise ConfigError(f"dvs: border must be an integer >= 1, got {b!r}")
        if self.interaction not in INTERACTIONS:
            raise ConfigError(
                f"dvs: interaction must be one of {', '.join(INTERACTIONS)}, "
                f"got {self.interaction!r}"
            )
        if not (is_finite_number(self.alpha) and 0 < self.alpha <= 1):
            raise ConfigError(f"dvs: alpha must be in (0, 1], got {self.alpha!r}")
        if not _positive(self.max_velocity):
            raise ConfigError(f"dvs: max_velocity must be > 0, got {self.max_velocity!r}")


def _refuse_random_weights(weights, command: str) -> None:
    if weights == "random":
        raise ConfigError(
            f"weights 'random' are for timing benchmarks only; {command} needs pretrained "
            "weights (or --backbone dense-sift)"
        )


# servo-sim ----------------------------------------------------------------------------------
#: servo-sim's stop/convergence protocols (vitvs_cli/sim/protocol.py) and texture filters
#: (vitvs_cli/sim/poster.py), spelled here so the config stays cheap to import.
PROTOCOLS = ("authors", "strict")
TEXTURE_FILTERS = ("bilinear", "mipmap")
#: The rulers of APE and length ratio (sim/metrics.py), and each protocol's own.
APE_REFERENCES = ("authors", "pbvs", "line")
PROTOCOL_APE_REFERENCE = {"authors": "authors", "strict": "pbvs"}
#: The controller options of the authors' benchmark code, set by protocol "authors": EMA from
#: the first twist, integer pixels, unknown depth -> 100 m, ORB with 1000 features.
AUTHORS_CONTROLLER = {
    "ema_start": "first",
    "round_pixels": True,
    "unknown_depth_m": 100.0,
    "features": "authors",
}


@flat_sections
@dataclass(frozen=True)
class ServoConfig(StrictConfig):
    """Everything one servo-sim run depends on (besides the scene). Defaults: the authors'.

    controller: the ViT-VS options; its seed seeds the pair selection and the perturbations,
    its gain, alpha and max_velocity are those of every method (dvs_gain replaces the gain of
    photometric VS, which works on another scale). A sparse method (sift, orb, akaze) is the
    controller with that backbone.
    protocol: "authors" (the stop rules, controller options AUTHORS_CONTROLLER, the authors'
    perturbed texture stream and rotation compensation by rolling the camera, as the authors'
    benchmark code does) or "strict" (servo-sim's own rules: settle/lost windows and
    divergence_factor, per-run perturbation seeds, rotation compensation on the image).
    settle_velocity, settle_window, lost_window and divergence_factor are strict's only.
    texture_filter: "bilinear" or "mipmap" (the poster renderer's).
    ape_reference: the ruler of APE and length ratio (sim/metrics.py): "authors" (their eval
    scripts; the default under --protocol authors), "pbvs" (the ideal PBVS run; strict's
    default) or "line"; None resolves to the protocol's.
    """

    config_name = "servo-sim"
    sections = ("controller",)

    method: str = "vitvs"
    controller: ViTVSConfig = dataclasses.field(default_factory=ViTVSConfig)
    rotation_compensation: bool = True
    dvs_gain: float = 1.0
    dt: float = 1.0
    max_iterations: int = 1500
    settle_velocity: float = 1e-4
    settle_window: int = 10
    lost_window: int = 10
    divergence_factor: float = 2.0
    perturb: str | None = None  # None, "authors" or "clipped"
    pose_seed: int = 41
    ape_reference: str | None = None  # None: the protocol's (APE_REFERENCES)
    protocol: str = "authors"
    texture_filter: str = "bilinear"

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(
                f"unknown method {self.method!r}; expected one of {', '.join(METHODS)}"
            )
        if self.protocol not in PROTOCOLS:
            raise ConfigError(
                f"--protocol must be one of {', '.join(PROTOCOLS)}, got {self.protocol!r}"
            )
        if self.texture_filter not in TEXTURE_FILTERS:
            raise ConfigError(
                f"--texture-filter must be one of {', '.join(TEXTURE_FILTERS)}, "
                f"got {self.texture_filter!r}"
            )
        fixed = dict(AUTHORS_CONTROLLER) if self.protocol == "authors" else {}
        if self.method in SPARSE_METHODS:
            fixed["backbone"] = self.method
        if any(getattr(self.controller, k) != v for k, v in fixed.items()):
            object.__setattr__(self, "controller", self.controller.replace(**fixed))
        c = self.controller
        if c.refine is None:  # the default: only the ViT-VS controller refines
            c = c.replace(refine=c.refine_mode if self.method == "vitvs" else "none")
        if c.rotation_fine is None:  # the default: only where the rotation is compensated
            c = c.replace(rotation_fine=c.fine_roll and self.compensates_rotation)
        if c.rotation_score is None:  # the default where it is used, else the paper's (unused)
            score = c.score_name if self.compensates_rotation else PAPER_ROTATION_SCORE
            c = c.replace(rotation_score=score)
        object.__setattr__(self, "controller", c)
        if self.method != "vitvs" and c.refine != "none":
            raise ConfigError(
                f"--refine {c.refine} is the ViT-VS controller's; --method {self.method} does "
                "not refine (use --method vitvs)"
            )
        if c.rotation_fine and not self.compensates_rotation:
            raise ConfigError(
                "--rotation-fine rolls after rotation compensation, which only --method vitvs "
                "runs (and not with --no-rotation-compensation)"
            )
        if self.perturb not in (None, "authors", "clipped"):
            raise ConfigError(f"--perturb must be authors or clipped, got {self.perturb!r}")
        textured = self.perturb is not None or self.texture_filter != "bilinear"
        if self.method == "pbvs" and textured:
            given = f"--perturb {self.perturb}" if self.perturb else "--texture-filter"
            raise ConfigError(
                f"{given}: --method pbvs reads no image (the true pose), so the poster's texture "
                "changes nothing; its row would be the unperturbed one under another label"
            )
        if self.ape_reference is None:
            object.__setattr__(self, "ape_reference", PROTOCOL_APE_REFERENCE[self.protocol])
        if self.ape_reference not in APE_REFERENCES:
            raise ConfigError(
                f"--ape-reference must be one of {', '.join(APE_REFERENCES)}, "
                f"got {self.ape_reference!r}"
            )
        for name in ("max_iterations", "settle_window", "lost_window"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0 < self.dt < math.inf:
            raise ConfigError(f"dt must be a finite number > 0, got {self.dt}")
        if not 0 < self.settle_velocity < math.inf:
            raise ConfigError(
                f"settle_velocity must be a finite number > 0, got {self.settle_velocity}"
            )
        if not 1 < self.divergence_factor < math.inf:
            raise ConfigError(
                f"divergence_factor must be a finite number > 1, got {self.divergence_factor}"
            )
        check_seed(self.pose_seed, "pose_seed")
        if self.method == "dvs":
            self.dvs  # noqa: B018 - validates
        self.stop_rules()  # validates (authors: max_iterations >= 300)
        _refuse_random_weights(self.controller.weights, "servo-sim")

    @property
    def seed(self) -> int:
        """The seed of pair selection and perturbations (the controller's)."""
        return self.controller.seed

    @property
    def control_gain(self) -> float:
        """The gain the method's controller uses (also used for its PBVS reference)."""
        return self.dvs_gain if self.method == "dvs" else self.controller.gain

    @property
    def dvs(self) -> DvsConfig:
        """The photometric VS options (method dvs)."""
        c = self.controller
        return DvsConfig(gain=self.dvs_gain, alpha=c.alpha, max_velocity=c.max_velocity)

    def stop_rules(self, method: str | None = None):
        """The stop rules of the protocol for the method, or for `method` ("pbvs": the ideal
        reference of the same run) (a sim.protocol.StopRules)."""
        from .sim.protocol import rules

        return rules(
            self.protocol,
            self.method if method is None else method,
            max_iterations=self.max_iterations,
            settle_velocity=self.settle_velocity,
            settle_window=self.settle_window,
            lost_window=self.lost_window,
            divergence_factor=self.divergence_factor,
        )

    @property
    def compensates_rotation(self) -> bool:
        """Rotation compensation runs before the loop (the ViT-VS method only)."""
        return self.method == "vitvs" and self.rotation_compensation

    @property
    def label(self) -> str:
        """Row label: method (and backbone, rotation compensation), perturbation, protocol and
        texture filter."""
        s = self.method
        c = self.controller
        if self.method == "vitvs":
            s += f" [{c.backbone}]" + ("" if self.rotation_compensation else " no-rot-comp")
            if self.rotation_compensation and c.score_name != PAPER_ROTATION_SCORE:
                s += f" rotation {c.score_name}"
            if self.rotation_compensation and c.fine_roll:
                s += " fine roll"
            if self.rotation_compensation and c.rotation_recheck != ViTVSConfig.rotation_recheck:
                s += f" recheck {c.rotation_recheck}{_recheck_suffix(c)}"
            if c.refine_mode != "none":  # the paper's method has no refine in its label
                s += f" refine {c.refine_mode}"
        s += f" perturbed ({self.perturb})" if self.perturb else " unperturbed"
        ruler = ""
        if self.ape_reference != PROTOCOL_APE_REFERENCE[self.protocol]:
            ruler = f", ape {self.ape_reference}"
        return s + f" [{self.protocol}, {self.texture_filter}{ruler}]"


def _recheck_suffix(c: ViTVSConfig) -> str:
    """The re-check options that differ from their defaults, for a row label."""
    names = {
        "rotation_recheck_window": "window",
        "rotation_recheck_drop": "drop",
        "rotation_recheck_floor": "floor",
        "rotation_recheck_max": "max",
    }
    out = [
        f"{k} {getattr(c, n):g}"
        for n, k in names.items()
        if getattr(c, n) != getattr(ViTVSConfig, n)
    ]
    return f" ({', '.join(out)})" if out else ""


# grasp-sim ----------------------------------------------------------------------------------
@flat_sections
@dataclass(frozen=True)
class GraspConfig(StrictConfig):
    """What a grasp-sim run depends on besides the scene file.

    controller: the ViT-VS options; `for_scene` takes input_size, beta, num_pairs, gain, alpha
    and max_velocity from the scene's [features] and [control]. Its seed also seeds the
    placements and base offsets. mask: "depth" (the default: the table plane removed from the
    depth image, sim/grasp/segment.py), "segmentation" (the simulator's perfect masks, an upper
    bound standing in for SAM) or "none".
    """

    config_name = "grasp-sim"
    sections = ("controller",)

    controller: ViTVSConfig = dataclasses.field(default_factory=ViTVSConfig)
    mask: str = "depth"
    rotation_compensation: bool = True
    renderer: str = "auto"

    def __post_init__(self) -> None:
        if self.mask not in MASK_MODES:
            raise ConfigError(f"--mask must be {', '.join(MASK_MODES)}, got {self.mask!r}")
        if self.renderer not in ("auto", "egl", "tiny"):
            raise ConfigError(f"--renderer must be auto, egl or tiny, got {self.renderer!r}")
        _refuse_random_weights(self.controller.weights, "grasp-sim")
        c = self.controller
        if c.rotation_fine is None:  # grasp-sim's default: off (GRASP_ROTATION_FINE)
            c = c.replace(rotation_fine=GRASP_ROTATION_FINE and self.rotation_compensation)
        if c.rotation_score is None:  # grasp-sim's default: the paper's (GRASP_ROTATION_SCORE)
            c = c.replace(rotation_score=GRASP_ROTATION_SCORE)
        object.__setattr__(self, "controller", c.resolved())

    @classmethod
    def for_scene(cls, scene, **options) -> GraspConfig:
        """The configuration with the controller options of a GraspScene's [features],
        [control] and [refine] sections, then `options` (flat, e.g. backbone="dense-sift",
        seed=1). The scene's [refine] options apply only with a refine mode other than none
        (given, or the backbone's default; the paper's configuration stays as it was);
        refine_options override them key by key."""
        f, c = scene.features, scene.control
        from_scene = {
            "input_size": f.input_size,
            "beta": f.beta,
            "num_pairs": f.num_pairs,
            "gain": c.gain,
            "alpha": c.alpha,
            "max_velocity": c.max_velocity,
        }
        refine = dict(options.pop("refine_options", None) or {})
        mode = options.get("refine")
        if mode is None:
            mode = default_refine(options.get("backbone", ViTVSConfig.backbone))
        if mode != "none":
            refine = {**scene.refine, **refine}
        return cls(**{**from_scene, **options, "refine_options": refine})

    @property
    def seed(self) -> int:
        return self.controller.seed

    @property
    def backbone(self) -> str:
        return self.controller.backbone

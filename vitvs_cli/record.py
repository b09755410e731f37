"""Rerun recordings (.rrd). Every rerun call of the project lives in this module.

Each kind of recording has its own application id and carries its own blueprint (the viewer
layout), so rerun never has to guess one and recordings of different kinds do not clash:

    kind      application id     written by
    match     vitvs-match        record_match          (vitvs match --rrd)
    rotate    vitvs-rotate       record_rotation       (vitvs rotate --rrd)
    servo     vitvs-servo-sim    ServoRecording        (vitvs servo-sim --record)
    grasp     vitvs-grasp-sim    GraspRecording        (vitvs grasp-sim --record)

2D conventions: pixels (u, v), (0, 0) = centre of the top-left pixel; rerun's image space has
(0, 0) at the top-left corner of that pixel, hence the +0.5 shift (_RR_OFFSET) on every 2D point.
Side-by-side "pair" views store every image once: the second image's entity carries a 2D
translation (Transform3D, x only) so both sit next to each other in one view, and the lines
between pairs are logged in that joint frame.

Entity tree of a match recording:
    match/desired/image, match/desired/points          desired view (PNG) and its matched points
    match/current                                       translation (desired width + gap, 0)
    match/current/image, match/current/points          current view (PNG) and its points
    match/pair/lines                                   one line per pair, in the joint frame
    match/summary                                      the command's summary (markdown)
A rotate recording: rotation/desired/image (once), then per candidate angle a (tag angle_<a>,
minus as m): rotation/<tag>/desired_points, rotation/<tag>/current (translation),
rotation/<tag>/current/image (JPEG), .../current/points, rotation/<tag>/lines;
rotation/scores (text), rotation/chart/scores and rotation/chart/chosen (bar charts).
Servo and grasp recordings: see LoopRecording. Points are labelled by their pair index.

Files are written under a temporary name and renamed when the recording is closed.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .config import finite_or_none
from .io import make_folder, temp_beside
from .matching import Correspondences
from .viz import pair_colors

_RR_OFFSET = 0.5  # our pixel centres are integers; rerun's are at +0.5
GAP_PX = 16.0  # space between the two images of a pair view
POINT_RADIUS = rr.Radius.ui_points(5.0)  # matched points: 5 screen points at any zoom
JPEG_QUALITY = 85

APP_IDS = {
    "match": "vitvs-match",
    "rotate": "vitvs-rotate",
    "servo": "vitvs-servo-sim",
    "grasp": "vitvs-grasp-sim",
}

GOAL_COLOR = (40, 200, 60)  # the goal (desired / ideal) camera frustum
CAMERA_COLOR = (255, 150, 0)  # the current camera frustum
REFERENCE_COLOR = (40, 200, 60)  # the PBVS reference path
TRAJECTORY_COLOR = (255, 150, 0)  # the camera's own path
DESIRED_POINT_COLOR = (40, 220, 60)
ERROR_COLOR = (255, 60, 60)
XYZ_COLORS = ((230, 60, 60), (60, 190, 60), (70, 110, 255))


# images -------------------------------------------------------------------------------------
def encoded_image(img: np.ndarray, lossy: bool) -> rr.EncodedImage | rr.Image:
    """An image to log: JPEG (lossy=True, for rendered frames) or PNG (exact input images).

    Either way it is stored compressed, not as raw pixels. Grey (H, W) or RGB (H, W, 3) uint8.
    """
    img = np.ascontiguousarray(img)
    if lossy:
        return rr.Image(img).compress(JPEG_QUALITY)
    bgr = img if img.ndim == 2 else img[:, :, ::-1]
    ok, buf = cv2.imencode(".png", bgr)
    if not ok:  # pragma: no cover - cv2 encodes every uint8 image
        return rr.Image(img)
    return rr.EncodedImage(contents=buf.tobytes(), media_type="image/png")


def _rr_px(px) -> np.ndarray:
    return np.asarray(px, np.float64).reshape(-1, 2) + _RR_OFFSET


def _pair_strips(desired_px, current_px, dx: float) -> list[np.ndarray]:
    """One segment per pair in the joint frame of a pair view (current shifted by dx)."""
    d, c = _rr_px(desired_px), _rr_px(current_px) + (dx, 0.0)
    return [np.array([a, b]) for a, b in zip(d, c, strict=True)]


def _labels(n: int) -> list[str]:
    return [str(i) for i in range(n)]


def _pair_bounds(w0: float, h0: float, w1: float, h1: float, x0: float = 0.0):
    """Visual bounds showing two images side by side (the left one starting at x0), with a
    margin: the viewer fills the view's aspect and would otherwise crop the outer edges."""
    w, h = w0 + GAP_PX + w1, max(h0, h1)
    m = 0.06 * w
    return rrb.VisualBounds2D(x_range=[x0 - m, x0 + w + m], y_range=[-m, h + m])


def summary_markdown(record: dict, title: str = "Run summary") -> str:
    """A run or trial record as markdown: scalars in a table, nested values as JSON."""
    rows, nested = [], []
    for k, v in record.items():
        if isinstance(v, dict | list | tuple):
            nested.append((k, v))
        elif isinstance(v, float):
            rows.append((k, f"{v:.4g}"))
        else:
            rows.append((k, str(v)))
    out = [f"## {title}", "", "| field | value |", "| --- | --- |"]
    out += [f"| {k} | {v} |" for k, v in rows]
    for k, v in nested:
        out += ["", f"**{k}**", "", "```json", json.dumps(v, indent=1, default=str), "```"]
    return "\n".join(out)


# the recording --------------------------------------------------------------------------------
class Recording:
    """A rerun recording streamed to a file; use as a context manager.

    blueprint: the viewer layout stored with the recording (rerun.blueprint.Blueprint).
    """

    def __init__(
        self,
        path: str | Path,
        application_id: str = "vitvs",
        recording_id=None,
        blueprint: rrb.Blueprint | None = None,
    ):
        self.path = Path(path)
        make_folder(self.path.parent, self.path)
        self._tmp = temp_beside(self.path)
        self.rec = rr.RecordingStream(application_id, recording_id=recording_id)
        self.rec.save(str(self._tmp), default_blueprint=blueprint)

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(keep=exc_type is None)

    def close(self, keep: bool = True) -> None:
        self.rec.flush(timeout_sec=30.0)
        self.rec.disconnect()
        if keep:
            from .io import naming_output

            with naming_output(self.path):  # an error names the file asked for, not the temp
                os.replace(self._tmp, self.path)
        elif self._tmp.exists():
            self._tmp.unlink()

    def set_step(self, step: int) -> None:
        self.rec.set_time("step", sequence=int(step))

    def image(self, entity: str, rgb: np.ndarray, static: bool = False, lossy: bool = False):
        self.rec.log(entity, encoded_image(rgb, lossy), static=static)

    def points(self, entity: str, px: np.ndarray, colors=None, labels=None, static=False):
        self.rec.log(
            entity,
            rr.Points2D(_rr_px(px), colors=colors, labels=labels, radii=POINT_RADIUS),
            static=static,
        )

    def text(self, entity: str, text: str, markdown: bool = False, static: bool = False):
        media = rr.MediaType.MARKDOWN if markdown else rr.MediaType.TEXT
        self.rec.log(entity, rr.TextDocument(text, media_type=media), static=static)

    def camera(
        self, entity: str, T_world_cam: np.ndarray, K, plane: float, static=False, color=None
    ) -> None:
        """A pinhole camera at pose T_world_cam (OpenCV frame = rerun's RDF), intrinsics K."""
        T = T_world_cam
        self.rec.log(entity, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=static)
        self.rec.log(
            entity,
            rr.Pinhole(
                image_from_camera=K.K,
                resolution=[K.width, K.height],
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=plane,
                color=color,
            ),
            static=static,
        )

    def scalar(self, entity: str, value: float) -> None:
        self.rec.log(entity, rr.Scalars(float(value)))

    def series(self, entity: str, name: str, color=None) -> None:
        """Name (and colour) of a time series, logged once."""
        self.rec.log(entity, rr.SeriesLines(names=name, colors=color), static=True)

    def translate2d(self, entity: str, dx: float, dy: float = 0.0) -> None:
        """A fixed 2D offset of an entity's subtree (pair views)."""
        self.rec.log(entity, rr.Transform3D(translation=[dx, dy, 0.0]), static=True)

    def matches(self, prefix: str, desired: np.ndarray, current: np.ndarray, corr: Correspondences):
        """Both images (PNG, once each), their points, the pair lines (see the module doc)."""
        colors = pair_colors(len(corr))
        labels = _labels(len(corr))
        dx = float(desired.shape[1]) + GAP_PX
        self.image(f"{prefix}/desired/image", desired)
        self.points(f"{prefix}/desired/points", corr.desired_px, colors, labels)
        self.translate2d(f"{prefix}/current", dx)
        self.image(f"{prefix}/current/image", current)
        self.points(f"{prefix}/current/points", corr.current_px, colors, labels)
        strips = _pair_strips(corr.desired_px, corr.current_px, dx)
        self.rec.log(f"{prefix}/pair/lines", rr.LineStrips2D(strips, colors=colors))


# match and rotate -----------------------------------------------------------------------------
def match_blueprint(desired_shape, current_shape) -> rrb.Blueprint:
    """desired | current (points under each image), the pair view with lines, the summary."""
    (h0, w0), (h1, w1) = desired_shape[:2], current_shape[:2]
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial2DView(
                    name="desired (points: pair index)",
                    origin="/match/desired",
                    contents=["/match/desired/**"],
                ),
                rrb.Spatial2DView(
                    name="current (points: pair index)",
                    origin="/match/current",
                    contents=["/match/current/**"],
                ),
            ),
            rrb.Horizontal(
                rrb.Spatial2DView(
                    name="pairs: desired | current",
                    origin="/match",
                    contents=["/match/desired/**", "/match/current/**", "/match/pair/lines"],
                    visual_bounds=_pair_bounds(w0, h0, w1, h1),
                ),
                rrb.TextDocumentView(name="summary", origin="/match/summary"),
                column_shares=[3, 1],
            ),
            row_shares=[1, 1],
        ),
        collapse_panels=True,
    )


def record_match(path, desired, current, corr: Correspondences, summary: str = "") -> Path:
    bp = match_blueprint(desired.shape, current.shape)
    with Recording(path, APP_IDS["match"], blueprint=bp) as r:
        r.set_step(0)
        r.matches("match", desired, current, corr)
        text = summary or f"{len(corr)} pairs"
        r.text("match/summary", f"```json\n{text}\n```" if summary else text, markdown=True)
    return Path(path)


def _angle_tag(a: float) -> str:
    return f"angle_{a:g}".replace("-", "m")


#: what each rotation score measures, for the chart and the score list of `rotate --rrd`
SCORE_TITLES = {
    "paper": "mean similarity",
    "buddies": "best-buddy share",
    "geometric": "consistent-pair share",
}


def rotation_blueprint(
    desired_shape, current_shapes: dict, best: float, score: str = "paper"
) -> rrb.Blueprint:
    """One cell (<= 4 angles: a grid; more: tabs) per candidate angle, scores as bars and text.

    current_shapes: {angle: shape of the rotated current image}."""
    h0, w0 = desired_shape[:2]
    angles = list(current_shapes)
    cells = []
    for a in angles:
        tag = _angle_tag(a)
        h1, w1 = current_shapes[a][:2]
        cells.append(
            rrb.Spatial2DView(
                name=f"{a:g} deg{' (chosen)' if a == best else ''}: desired | rotated current",
                origin=f"/rotation/{tag}",
                contents=[
                    "/rotation/desired/image",
                    f"/rotation/{tag}/**",
                ],
                visual_bounds=_pair_bounds(w0, h0, w1, h1),
            )
        )
    n = len(cells)
    if n <= 4:
        views = rrb.Grid(*cells, grid_columns=2 if n > 1 else 1)
    else:
        views = rrb.Tabs(*cells, active_tab=list(angles).index(best))
    return rrb.Blueprint(
        rrb.Horizontal(
            views,
            rrb.Vertical(
                rrb.BarChartView(
                    name=f"{SCORE_TITLES.get(score, score)} by angle (green: chosen {best:g} deg)",
                    origin="/rotation/chart",
                    plot_legend=rrb.PlotLegend(visible=False),
                ),
                rrb.TextDocumentView(name="scores", origin="/rotation/scores"),
            ),
            column_shares=[3, 1],
        ),
        collapse_panels=True,
    )


def record_rotation(path, desired, rotated: dict, result) -> Path:
    """rotated: {angle: rotated current image}; result: RotationResult.

    The desired image is stored once (PNG); each rotated current image once (JPEG: it has
    already been resampled)."""
    shapes = {a: im.shape for a, im in rotated.items()}
    bp = rotation_blueprint(desired.shape, shapes, result.angle_deg, result.score)
    with Recording(path, APP_IDS["rotate"], blueprint=bp) as r:
        r.set_step(0)
        r.image("rotation/desired/image", desired, static=True)
        dx = float(desired.shape[1]) + GAP_PX
        for a, im in rotated.items():
            tag = f"rotation/{_angle_tag(a)}"
            corr = result.matches[a]
            colors, labels = pair_colors(len(corr)), _labels(len(corr))
            r.points(f"{tag}/desired_points", corr.desired_px, colors, labels)
            r.translate2d(f"{tag}/current", dx)
            r.image(f"{tag}/current/image", im, lossy=True)
            r.points(f"{tag}/current/points", corr.current_px, colors, labels)
            strips = _pair_strips(corr.desired_px, corr.current_px, dx)
            r.rec.log(f"{tag}/lines", rr.LineStrips2D(strips, colors=colors))
        order = sorted(result.scores)
        vals = np.array([result.scores[a] for a in order], np.float64)
        vals = np.where(np.isfinite(vals), vals, 0.0)
        chosen = np.where(np.array(order) == result.angle_deg, vals, 0.0)
        width = 0.8 * min(np.diff(order)) if len(order) > 1 else 1.0
        widths = [width] * len(order)
        order = [a - width / 2 for a in order]  # the viewer draws a bar from its abscissa on
        r.rec.log(
            "rotation/chart/scores",
            rr.BarChart(vals, abscissa=order, widths=widths, color=[150, 150, 150]),
        )
        r.rec.log(
            "rotation/chart/chosen",
            rr.BarChart(chosen, abscissa=order, widths=widths, color=list(GOAL_COLOR)),
        )
        title = SCORE_TITLES.get(result.score, result.score)
        lines = [f"**best angle: {result.angle_deg:g} deg**, score {result.score}", ""] + [
            f"- {a:g} deg: {title} {s:.4f} ({len(result.matches[a])} pairs)"
            if np.isfinite(s)
            else f"- {a:g} deg: not scored ({len(result.matches[a])} pairs)"
            for a, s in result.scores.items()
        ]
        lines += ["", "Rotated current images are stored as JPEG (lossy)."]
        r.text("rotation/scores", "\n".join(lines), markdown=True)
    return Path(path)


# reading back ---------------------------------------------------------------------------------
def read_entities(path: str | Path) -> set[str]:
    """Entity paths in an .rrd file, read with rerun's own reader."""
    from rerun.chunk import RrdReader

    return {c.entity_path for c in RrdReader(str(path)).stream().to_chunks()}


def read_blueprint(path: str | Path) -> dict:
    """The blueprint stored in an .rrd file, read with rerun's own reader.

    Returns {"application_id": str, "views": [{"name", "kind", "origin", "contents"}]}
    (contents: the view's query expressions); {} when the file has no blueprint."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    stores = reader.blueprints()
    if not stores:
        return {}
    views: dict[str, dict] = {}
    for c in reader.stream(store=stores[0]).to_chunks():
        ep = c.entity_path
        if not ep.startswith("/view/"):
            continue
        vid = ep.split("/")[2]
        v = views.setdefault(vid, {"contents": []})
        rb = c.to_record_batch()
        for col, key in (
            ("ViewBlueprint:display_name", "name"),
            ("ViewBlueprint:space_origin", "origin"),
            ("ViewBlueprint:class_identifier", "kind"),
        ):
            if col in rb.schema.names:
                v[key] = rb.column(col).to_pylist()[-1][0]
        if "ViewContents:query" in rb.schema.names:
            v["contents"] = list(rb.column("ViewContents:query").to_pylist()[-1])
    return {"application_id": stores[0].application_id, "views": list(views.values())}


def read_rows(path: str | Path, entity: str, component: str) -> list[tuple[int | None, object]]:
    """(step, value) of every row of `entity` that has `component` (e.g. "Points2D:positions"),
    sorted by step; step is None for static rows. Read with rerun's own reader."""
    from rerun.chunk import RrdReader

    out = []
    for c in RrdReader(str(path)).stream().to_chunks():
        if c.entity_path != entity:
            continue
        rb = c.to_record_batch()
        if component not in rb.schema.names:
            continue
        steps = rb.column("step").to_pylist() if "step" in rb.schema.names else [None] * rb.num_rows
        for t, v in zip(steps, rb.column(component).to_pylist(), strict=True):
            if v is not None:
                out.append((t, v))
    return sorted(out, key=lambda tv: -1 if tv[0] is None else tv[0])


def read_application_id(path: str | Path) -> str:
    """The application id of the (first) recording in an .rrd file."""
    from rerun.chunk import RrdReader

    return RrdReader(str(path)).recordings()[0].application_id


# servo loops ----------------------------------------------------------------------------------
TWIST = ("vx", "vy", "vz", "wx", "wy", "wz")


def loop_blueprint(
    kind: str, K, extra_3d_excluded=(), masks: bool = False, eye=None
) -> rrb.Blueprint:
    """Servo / grasp layout: 3D world, current image, pair view | grouped plots, summary.

    eye: optional (position (3,), look_target (3,)) of the 3D view's camera, world frame."""
    w, h = float(K.width), float(K.height)
    curves = "/curves"

    def single(name: str, entity: str) -> rrb.TimeSeriesView:  # one series, no legend
        return rrb.TimeSeriesView(
            name=name,
            origin=curves,
            contents=[f"{curves}/{entity}"],
            plot_legend=rrb.PlotLegend(visible=False),
        )

    plots = [
        single("translation error (m)", "translation_error_m"),
        single("rotation error (deg)", "rotation_error_deg"),
        single("feature error |e| (normalised image coords; dvs: grey levels)", "feature_error"),
        single("pair distance (px, median)", "pixel_error_px"),
        rrb.TimeSeriesView(
            name="twist linear vx vy vz (m/s)",
            origin=f"{curves}/twist",
            contents=[f"{curves}/twist/{n}" for n in TWIST[:3]],
        ),
        rrb.TimeSeriesView(
            name="twist angular wx wy wz (rad/s)",
            origin=f"{curves}/twist",
            contents=[f"{curves}/twist/{n}" for n in TWIST[3:]],
        ),
        single("pairs", "pairs"),
    ]
    image_contents = ["/world/camera/image/**"] + (["/world/camera/mask"] if masks else [])
    pair_contents = ["/world/camera/image", "/world/camera/image/points", "/world/camera/pair/**"]
    if kind == "grasp":
        world = "world: ideal camera green, desired blue, current + path orange"
    else:
        world = "world: goal + PBVS reference green, current + path orange"
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial3DView(
                    name=world,
                    origin="/world",
                    contents=["+ /world/**", "- /world/camera/pair/**"]
                    + [f"- {e}" for e in extra_3d_excluded],
                    eye_controls=None
                    if eye is None
                    else rrb.EyeControls3D(
                        position=eye[0], look_target=eye[1], eye_up=[0.0, 0.0, 1.0]
                    ),
                ),
                rrb.Spatial2DView(
                    name="current image: points, desired (green), error (red)",
                    origin="/world/camera",
                    contents=image_contents,
                    visual_bounds=rrb.VisualBounds2D(x_range=[0.0, w], y_range=[0.0, h]),
                ),
                rrb.Spatial2DView(
                    name="pairs: desired | current",
                    origin="/world/camera",
                    contents=pair_contents,
                    visual_bounds=_pair_bounds(w, h, w, h, x0=-(w + GAP_PX)),
                ),
                column_shares=[0.32, 0.28, 0.40],
            ),
            rrb.Horizontal(
                rrb.Grid(*plots, grid_columns=3),
                rrb.TextDocumentView(name="summary", origin="/run/summary"),
                column_shares=[0.72, 0.28],
            ),
            row_shares=[0.55, 0.45],
        ),
        rrb.TimePanel(timeline="step", play_state="following", state="collapsed"),
        collapse_panels=True,
    )


class LoopRecording(Recording):
    """What a servo loop logs, whatever the world. Timeline "step" = control iteration.

    Entities:
        world/desired_camera           the goal pose: green frustum (static)
        world/camera                   current pose (OpenCV frame: RDF), orange frustum, with
        world/camera/image             the image (JPEG) seen from that pose, and in its pixels:
        world/camera/image/points          current matched points (labels: pair index)
        world/camera/image/desired_points  the desired points of the same pairs (green)
        world/camera/image/error           arrows current -> desired point
        world/camera/pair              2D offset (-(width + gap), 0): the pair view's left side
        world/camera/pair/desired      the desired image (stored once), .../pair/points its points
        world/camera/pair/lines        one line per pair, desired -> current
        world/pose                     current pose axes, every `record_every` steps
        world/trajectory               camera centres so far, every `record_every` steps
        world/reference                the PBVS reference path (reference())
        curves/translation_error_m, curves/rotation_error_deg, curves/feature_error (|e|,
        normalised image coords; dvs: grey levels), curves/pixel_error_px (median pair
        distance; none without pairs, as for dvs), curves/pairs,
        curves/twist/{vx, vy, vz, wx, wy, wz}   one row per iteration
        run/summary                    the run's record (summary()), or what the loop saw
    The camera, its image and the pair entities are logged together every `image_every`
    iterations, so an image always sits on the frustum it was taken from; the pose and the
    trajectory every `record_every` iterations. The last iteration is always logged in full.
    """

    TWIST = TWIST

    def __init__(
        self,
        path,
        application_id: str,
        K,
        desired_rgb,
        image_every: int = 5,
        record_every: int = 1,
        blueprint: rrb.Blueprint | None = None,
    ):
        super().__init__(path, application_id=application_id, blueprint=blueprint)
        self.K = K
        self.desired = desired_rgb
        self.image_every = max(1, int(image_every))
        self.record_every = max(1, int(record_every))
        self._centres: list[np.ndarray] = []
        self._pending: tuple | None = None  # the last iteration, if not yet logged in full
        self._last_it = -1
        self._summary_done = False
        self._seen: dict = {}
        w = float(K.width) + GAP_PX
        self.translate2d("world/camera/pair", -w)
        self.image("world/camera/pair/desired", desired_rgb, static=True)
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        names = {
            "translation_error_m": "translation error (m)",
            "rotation_error_deg": "rotation error (deg)",
            "feature_error": "feature error |e| (normalised; dvs: grey levels)",
            "pixel_error_px": "pair distance (px, median)",
            "pairs": "pairs",
        }
        for e, n in names.items():
            self.series(f"curves/{e}", n)
        for i, n in enumerate(TWIST):
            self.series(f"curves/twist/{n}", n, XYZ_COLORS[i % 3])

    def _camera(self, entity: str, T: np.ndarray, static: bool = False, color=None) -> None:
        self.camera(entity, T, self.K, 0.1, static, color)

    def log_iteration(self, it: int, T_world_cam, rgb, step, T_world_ref) -> bool:
        """Log iteration `it` (the pose `rgb` was taken at, its StepResult); errors are against
        T_world_ref. Returns True when this iteration's images were logged."""
        from .geometry import pose_error

        self.set_step(it)
        self._last_it = it
        corr = step.correspondences
        self._centres.append(np.asarray(T_world_cam, float)[:3, 3].copy())
        pose = it % self.record_every == 0
        if pose:
            self._pose(T_world_cam)
        images = it % self.image_every == 0
        if images:
            self._images(T_world_cam, rgb, corr)
        self._pending = None if (images and pose) else (it, T_world_cam, rgb, corr, pose, images)
        if step.ok:
            self.scalar("curves/feature_error", step.error_norm)
            if np.isfinite(px := step.pixel_error_px):
                self.scalar("curves/pixel_error_px", px)
        self.scalar("curves/pairs", len(corr))
        for name, v in zip(TWIST, step.twist, strict=True):
            self.scalar(f"curves/twist/{name}", v)
        t, r = pose_error(T_world_cam, T_world_ref)
        self.scalar("curves/translation_error_m", t)
        self.scalar("curves/rotation_error_deg", np.degrees(r))
        self._seen = {
            "iterations logged": it + 1,
            "last feature error |e| (normalised)": float(step.error_norm) if step.ok else None,
            "last pair distance (px)": finite_or_none(step.pixel_error_px) if step.ok else None,
            "last pairs": len(corr),
            "last translation error (m)": float(t),
            "last rotation error (deg)": float(np.degrees(r)),
        }
        return images

    def _pose(self, T) -> None:
        T = np.asarray(T, float)
        self.rec.log(
            "world/pose",
            rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]),
            rr.TransformAxes3D(0.05),
        )
        self.rec.log(
            "world/trajectory",
            rr.LineStrips3D(
                [np.array(self._centres)],
                colors=[TRAJECTORY_COLOR],
                radii=rr.Radius.ui_points(2.0),
            ),
        )

    def _images(self, T, rgb, corr: Correspondences) -> None:
        self._camera("world/camera", T, color=CAMERA_COLOR)
        self.rec.log("world/camera/image", encoded_image(rgb, lossy=True))
        colors, labels = pair_colors(len(corr)), _labels(len(corr))
        self.points("world/camera/image/points", corr.current_px, colors, labels)
        n = len(corr)
        self.points("world/camera/image/desired_points", corr.desired_px, [DESIRED_POINT_COLOR] * n)
        self.rec.log(
            "world/camera/image/error",
            rr.Arrows2D(
                origins=_rr_px(corr.current_px),
                vectors=np.asarray(corr.desired_px, float).reshape(-1, 2)
                - np.asarray(corr.current_px, float).reshape(-1, 2),
                colors=[ERROR_COLOR] * n,
            ),
        )
        self.points("world/camera/pair/points", corr.desired_px, colors, labels)
        dx = float(self.K.width) + GAP_PX
        strips = _pair_strips(corr.desired_px, corr.current_px, dx)
        self.rec.log("world/camera/pair/lines", rr.LineStrips2D(strips, colors=colors))
        self._after_images()

    def _after_images(self) -> None:
        """Hook: what a world logs with every image (masks, the robot)."""

    def flush_last(self) -> None:
        """Log the last iteration in full if its image or pose was skipped (called by close)."""
        if self._pending is None:
            return
        it, T, rgb, corr, pose, images = self._pending
        self._pending = None
        self.set_step(it)
        if not pose:
            self._pose(T)
        if not images:
            self._images(T, rgb, corr)

    def reference(self, pbvs_poses) -> None:
        """The PBVS reference trajectory (M, 4, 4) camera poses, drawn as a green path."""
        poses = np.asarray(pbvs_poses, float).reshape(-1, 4, 4)
        if len(poses):
            self.rec.log(
                "world/reference",
                rr.LineStrips3D(
                    [poses[:, :3, 3]], colors=[REFERENCE_COLOR], radii=rr.Radius.ui_points(2.0)
                ),
                static=True,
            )

    def summary(self, record: dict, title: str = "Run summary") -> None:
        """The run's record (method, stop reason, convergence, errors...) as a table."""
        self.text("run/summary", summary_markdown(record, title), markdown=True, static=True)
        self._summary_done = True

    def close(self, keep: bool = True) -> None:
        if keep:
            self.flush_last()
            if not self._summary_done:
                self.summary(self._seen, "What the recording saw")
        super().close(keep)


class ServoRecording(LoopRecording):
    """One servoing run: the poster world in 3D, the camera with its image, matches, curves.

    Entities: those of LoopRecording, plus world/poster (textured mesh, static; world frame of
    the poster scene, z up). Call finish(record, arrays) before close() to add the run
    summary, the PBVS reference and the final pose.
    """

    def __init__(
        self,
        path,
        scene,
        texture,
        desired_rgb,
        T_world_goal,
        image_every: int = 5,
        record_every: int = 1,
    ):
        corners = np.asarray(scene.poster_corners_world(), float)  # TL, TR, BR, BL
        goal = np.asarray(T_world_goal, float)[:3, 3]
        target = 0.5 * (corners.mean(axis=0) + goal)
        reach = max(float(np.linalg.norm(goal - corners.mean(axis=0))), 0.1)
        eye = (target + reach * np.array([2.2, -2.4, 1.6]), target)
        bp = loop_blueprint("servo", scene.intrinsics, eye=eye)
        super().__init__(
            path,
            APP_IDS["servo"],
            scene.intrinsics,
            desired_rgb,
            image_every,
            record_every,
            blueprint=bp,
        )
        self.T_goal = T_world_goal
        small = texture[:: max(1, texture.shape[0] // 256), :: max(1, texture.shape[1] // 256)]
        self.rec.log(
            "world/poster",
            rr.Mesh3D(
                vertex_positions=corners,
                triangle_indices=[[0, 1, 2], [0, 2, 3]],
                vertex_texcoords=[[0, 0], [1, 0], [1, 1], [0, 1]],
                albedo_texture=np.ascontiguousarray(small),
            ),
            static=True,
        )
        self._camera("world/desired_camera", T_world_goal, static=True, color=GOAL_COLOR)

    def step(self, it: int, T_world_cam: np.ndarray, frame, step) -> None:
        self.log_iteration(it, T_world_cam, frame.rgb, step, self.T_goal)

    def finish(self, record: dict, arrays: dict) -> None:
        """The run's record as the summary and arrays["pbvs_poses"] as the reference path."""
        if "pbvs_poses" in arrays:
            self.reference(arrays["pbvs_poses"])
        self.summary(record)


class GraspRecording(LoopRecording):
    """One grasp-sim trial: the robot, the camera with its images, masks, matches and curves.

    Entities: those of LoopRecording, plus (world frame of the grasp scene: z up, the table
    surface at z = 0):
        world/table, world/support     static boxes
        world/desired_camera           the desired view (reference instance): blue frustum
        world/ideal_camera             the desired camera carried over to this trial's object:
                                       the goal (green frustum); errors are against it
        world/camera/mask              the current segmentation mask, with every image
        world/camera/pair/mask         the desired mask (static)
        world/robot                    link origins of the arm, joined (a skeleton)
        world/object                   the test instance's bounding box
        world/trajectory_all           the whole camera path (servo and grasp), at the end
        trial/spec                     which trial this is (text)
        run/summary                    the trial's record, at the end (finish())
    """

    def __init__(
        self,
        path,
        scene,
        desired_rgb,
        desired_mask,
        spec,
        image_every: int = 5,
        record_every: int = 1,
    ):
        cx, cy = scene.table["centre_xy_m"]
        target = np.array([cx + 0.15, cy, 0.2])  # the work space in front of the arm
        eye = (target + np.array([0.55, -0.85, 0.45]), target)
        bp = loop_blueprint("grasp", scene.intrinsics, masks=True, eye=eye)
        super().__init__(
            path,
            APP_IDS["grasp"],
            scene.intrinsics,
            desired_rgb,
            image_every,
            record_every,
            blueprint=bp,
        )
        rec = self.rec
        self._mask = None
        self._robot = None
        t = scene.table
        rec.log(
            "world/table",
            rr.Boxes3D(
                centers=[[*t["centre_xy_m"], -t["size_m"][2] / 2]],
                half_sizes=[[s / 2 for s in t["size_m"]]],
                colors=[[int(255 * c) for c in t["rgba"][:3]]],
                fill_mode="solid",
            ),
            static=True,
        )
        if scene.support is not None:
            s = scene.support
            rec.log(
                "world/support",
                rr.Boxes3D(
                    centers=[[*s["centre_xy_m"], s["size_m"][2] / 2]],
                    half_sizes=[[v / 2 for v in s["size_m"]]],
                    colors=[[int(255 * c) for c in s["rgba"][:3]]],
                    fill_mode="solid",
                ),
                static=True,
            )
        self.spec_text = (
            f"trial {spec.trial}: {spec.category} / {spec.instance} (repeat {spec.index})"
        )
        self.text("trial/spec", self.spec_text, static=True)
        masks = rr.AnnotationContext(
            [(0, "background", (0, 0, 0, 0)), (1, "object", (255, 0, 200))]
        )
        rec.log("world/camera", masks, static=True)  # for both masks: the object in magenta
        if desired_mask is not None:
            rec.log(
                "world/camera/pair/mask",
                rr.SegmentationImage(np.asarray(desired_mask).astype(np.uint8), opacity=0.3),
                static=True,
            )

    def _camera(self, entity: str, T: np.ndarray, static: bool = False, color=None) -> None:
        self.camera(entity, T, self.K, 0.05, static, color)

    def start(self, T_world_desired: np.ndarray, T_world_ideal: np.ndarray) -> None:
        """The desired camera (reference instance) and the ideal one (the goal) for this trial."""
        self._camera("world/desired_camera", T_world_desired, static=True, color=(90, 140, 255))
        self._camera("world/ideal_camera", T_world_ideal, static=True, color=GOAL_COLOR)

    def step(self, it: int, frame, mask, step, links_xyz, object_aabb, T_world_ideal) -> None:
        """One servo iteration: the frame it used, its mask (or None), the StepResult, the
        arm's link origins (N, 3) and the object's bounding box (lo (3,), hi (3,))."""
        self._mask = mask
        self._robot = (np.asarray(links_xyz, float), object_aabb)
        self.log_iteration(it, frame.T_world_cam, frame.rgb, step, T_world_ideal)

    def _pose(self, T) -> None:
        super()._pose(T)
        if self._robot is not None:
            links, aabb = self._robot
            self.rec.log("world/robot", rr.LineStrips3D([links], radii=0.01))
            lo, hi = (np.asarray(a, float) for a in aabb)
            self.rec.log(
                "world/object", rr.Boxes3D(centers=[(lo + hi) / 2], half_sizes=[(hi - lo) / 2])
            )

    def _after_images(self) -> None:
        if self._mask is not None:
            m = np.asarray(self._mask).astype(np.uint8)
            self.rec.log("world/camera/mask", rr.SegmentationImage(m, opacity=0.3))

    def finish(self, record: dict, arrays: dict) -> None:
        """The whole camera path (servo and grasp) and the trial's record as the summary."""
        poses = np.asarray(arrays.get("camera_poses", np.zeros((0, 4, 4))))
        if len(poses):
            self.rec.log(
                "world/trajectory_all",
                rr.LineStrips3D(
                    [poses[:, :3, 3]], colors=[[200, 200, 200]], radii=rr.Radius.ui_points(1.5)
                ),
                static=True,
            )
        self.flush_last()
        self.summary(record, f"Trial summary: {self.spec_text}")
        # kept for readers of older recordings: the record as JSON
        self.text("trial/summary", json.dumps(record, indent=2, default=str), static=True)


__all__ = [
    "APP_IDS",
    "GraspRecording",
    "LoopRecording",
    "Recording",
    "ServoRecording",
    "encoded_image",
    "loop_blueprint",
    "match_blueprint",
    "read_application_id",
    "read_blueprint",
    "read_entities",
    "read_rows",
    "record_match",
    "record_rotation",
    "rotation_blueprint",
    "summary_markdown",
]

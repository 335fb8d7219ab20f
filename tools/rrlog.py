"""Rerun logging: one small ``log_*`` function per kind of thing, and the default blueprint.

One recording per command run (DESIGN.md). Entity paths::

    description                      static TextDocument (markdown): what the recording holds
    world/cameras/<cam>              static Transform3D + Pinhole
    world/cameras/<cam>/image        RGB frame (JPEG; every n-th frame, ``RecordingOptions``)
    world/cameras/<cam>/silhouette   segmentation image (class 1 = subject)
    world/hull/surface               surface voxels, coloured by height (shown)
    world/hull/solid                 occupied voxels as boxes (hidden by the blueprint; on
                                     the image frames only)
    world/skeleton                   static AnnotationContext: joint names and bones
    world/skeleton/truth|estimate    Points3D with keypoint ids and a class id
    features/volume/{counts,distances}   the 16x36 descriptor images the filter compared
    models/<action>/latent|paths|particles
    selection/action                 StateChange: the selected model's name
    selection/truth                  StateChange: the true action (when the capture has labels)
    selection/log                    TextLog, one line per frame
    metrics/error_mm/<method>        per-frame error (only with ground truth)
    metrics/budget_mm/<figure>       a track's error budget per frame (evaluate --budget --rrd)
    metrics/voxels/...               voxel counts

The camera views draw the 3D skeletons and the hull surface through each camera's Pinhole
(the blueprint adds ``/world/skeleton/**`` and ``/world/hull/surface`` to their contents), so
nothing is logged twice in 2D. Timelines: ``frame`` (sequence) and ``time`` (seconds).

``RecordingOptions`` (set once by the command line, ``options(...)``): which frames carry
camera images, and a live viewer to stream to besides the file (``--connect``, ``--serve``,
``--spawn``).
"""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from hulltrack.motion.skeleton import BONES, JOINTS
from hulltrack.recon.camera import Camera
from hulltrack.tools.io.atomic import atomic_path
from hulltrack.tools.rrd_options import (  # noqa: F401 (re-exported: one import for callers)
    DEFAULT_GRPC,
    RecordingOptions,
    current_options,
    options,
    options_from_args,
    set_options,
)

log = logging.getLogger(__name__)

APP_ID = "hulltrack"
# the skeletons' class ids in the AnnotationContext of ``world/skeleton``
SKELETON_CLASSES = {"truth": 1, "estimate": 2}
TRUTH_COLOR = (40, 200, 80)
ESTIMATE_COLOR = (230, 60, 50)
# one colour per action model, cycled
MODEL_COLORS = np.array(
    [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
     (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)],
    dtype=np.uint8,
)


def _live_sink(opts: RecordingOptions):
    """The rerun sink of ``opts.live`` (the viewer started first for "spawn")."""
    if opts.live == "connect":
        return rr.GrpcSink(opts.url or DEFAULT_GRPC)
    if opts.live == "serve":
        log.info("serving the recording live: watch it with `rerun %s`", DEFAULT_GRPC)
        return rr.GrpcServerSink()
    # the viewer of this environment, found without the venv on PATH
    beside = Path(sys.executable).with_name("rerun")
    rr.spawn(connect=False, executable_path=str(beside) if beside.exists() else None)
    return rr.GrpcSink(DEFAULT_GRPC)


@contextlib.contextmanager
def recording(path: str | Path | None, blueprint: rrb.Blueprint | None = None,
              name: str = APP_ID) -> Iterator[rr.RecordingStream | None]:
    """A recording saved to ``path``, written to a temp file and renamed when the block ends
    (``atomic.atomic_path``; on an exception nothing is left behind).

    Yields None when ``path`` is None, so callers can pass ``rec`` to the ``log_*`` functions
    unconditionally (they do nothing on None). With a live mode in ``current_options()`` the
    same stream also goes to a viewer.
    """
    if path is None:
        yield None
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    opts = current_options()
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(APP_ID)
        if opts.live is None:
            rec.save(tmp, default_blueprint=blueprint)
        else:
            rec.set_sinks(rr.FileSink(str(tmp)), _live_sink(opts), default_blueprint=blueprint)
        rec.send_recording_name(name)
        try:
            yield rec
        except BaseException:
            # let go of the temp file before atomic_path removes it
            with contextlib.suppress(Exception):
                rec.disconnect()
            raise
        try:
            rec.flush()
        except RuntimeError as exc:  # an unreachable viewer must not cost the file
            if opts.live is None:
                raise
            log.warning("live viewer: %s; the recording is in %s", exc, path)
        rec.disconnect()  # the file is complete only once the stream lets go of it


def set_frame(rec: rr.RecordingStream | None, frame: int, fps: float) -> None:
    """Set both timelines for ``frame``."""
    if rec is None:
        return
    rec.set_time("frame", sequence=int(frame))
    rec.set_time("time", duration=float(frame) / float(fps))


def log_cameras(rec: rr.RecordingStream | None, cameras: Sequence[Camera]) -> None:
    """Each camera once, static: its pose (camera to world) and its Pinhole."""
    if rec is None:
        return
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for cam in cameras:
        rec.log(
            f"world/cameras/{cam.name}",
            rr.Transform3D(translation=cam.center, mat3x3=cam.R.T),
            rr.Pinhole(image_from_camera=cam.K, resolution=[cam.width, cam.height],
                       camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.4),
            static=True,
        )


def log_images(rec: rr.RecordingStream | None, images: Mapping[str, np.ndarray],
               jpeg_quality: int | None = -1) -> None:
    """RGB frames per camera, JPEG-compressed at ``jpeg_quality`` (-1: the options'; None:
    uncompressed)."""
    if rec is None:
        return
    if jpeg_quality == -1:
        jpeg_quality = current_options().jpeg_quality
    for name, img in images.items():
        image = rr.Image(img)
        if jpeg_quality is not None:
            image = image.compress(jpeg_quality=jpeg_quality)
        rec.log(f"world/cameras/{name}/image", image)


def log_silhouettes(rec: rr.RecordingStream | None, masks: Mapping[str, np.ndarray]) -> None:
    """Silhouettes per camera as segmentation images (class 1 = subject)."""
    if rec is None:
        return
    for name, mask in masks.items():
        rec.log(f"world/cameras/{name}/silhouette",
                rr.SegmentationImage(np.asarray(mask, dtype=np.uint8), opacity=0.5))


def log_annotations(rec: rr.RecordingStream | None) -> None:
    """Once, static: the skeletons' classes (truth, estimate) with the 17 joint names as
    keypoints and the bones as keypoint connections, and the silhouettes' subject class."""
    if rec is None:
        return
    keypoints = [rr.AnnotationInfo(id=k, label=name) for k, name in enumerate(JOINTS)]
    colors = {"truth": TRUTH_COLOR, "estimate": ESTIMATE_COLOR}
    rec.log("world/skeleton", rr.AnnotationContext([
        rr.ClassDescription(info=rr.AnnotationInfo(id=cid, label=which, color=colors[which]),
                            keypoint_annotations=keypoints, keypoint_connections=list(BONES))
        for which, cid in SKELETON_CLASSES.items()]), static=True)
    rec.log("world/cameras", rr.AnnotationContext(
        [rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0, 0)),
         rr.AnnotationInfo(id=1, label="subject", color=(60, 140, 255, 160))]), static=True)


def log_skeleton(rec: rr.RecordingStream | None, which: str, joints: np.ndarray) -> None:
    """17 joints under ``world/skeleton/<which>`` ("truth" or "estimate"): keypoint ids and
    the class id of ``log_annotations``, which names them and draws the bones (in 3D and,
    through the pinholes, over every camera image)."""
    if rec is None:
        return
    joints = np.asarray(joints, dtype=np.float32)
    rec.log(f"world/skeleton/{which}",
            rr.Points3D(joints, radii=0.02, class_ids=SKELETON_CLASSES[which],
                        keypoint_ids=np.arange(len(joints))))


def height_colors(z: np.ndarray) -> np.ndarray:
    """(N,) heights -> (N, 3) uint8 colours on a blue-to-yellow ramp."""
    z = np.asarray(z, dtype=np.float64)
    t = (z - z.min()) / max(float(np.ptp(z)), 1e-9) if len(z) else z
    lo, hi = np.array([40, 60, 200.0]), np.array([250, 220, 40.0])
    return (lo + t[:, None] * (hi - lo)).astype(np.uint8)


def log_hull(rec: rr.RecordingStream | None, body_points: np.ndarray,
             surface_points: np.ndarray, voxel: float, solid: bool = True) -> None:
    """The hull's surface voxels coloured by height (``world/hull/surface``, shown) and all
    its voxels as boxes of the voxel size (``world/hull/solid``, hidden by the blueprint:
    they would cover the surface). ``solid``: log the boxes at this frame (the recordings
    do on their image frames only: the boxes are two thirds of a recording without images)."""
    if rec is None:
        return
    if solid:
        half = np.full(3, voxel / 2, dtype=np.float32)
        rec.log("world/hull/solid", rr.Boxes3D(centers=np.asarray(body_points, np.float32),
                                               half_sizes=half, colors=(180, 180, 190),
                                               fill_mode="solid"))
    sp = np.asarray(surface_points, np.float32)
    rec.log("world/hull/surface", rr.Points3D(sp, radii=voxel / 2,
                                              colors=height_colors(sp[:, 2]) if len(sp) else None))


def log_scalar(rec: rr.RecordingStream | None, path: str, value: float) -> None:
    """One value of a time series."""
    if rec is None:
        return
    rec.log(path, rr.Scalars([float(value)]))


def log_volume_descriptor(rec: rr.RecordingStream | None, descriptor: np.ndarray,
                          n_height: int = 16, n_azimuth: int = 36,
                          path: str = "features/volume") -> None:
    """The 1152-D descriptor as two 16x36 images: counts and mean distances (top row = top)."""
    if rec is None:
        return
    d = np.asarray(descriptor, dtype=np.float32).reshape(2, n_height, n_azimuth)
    rec.log(f"{path}/counts", rr.Tensor(d[0][::-1], dim_names=["height", "azimuth"]))
    rec.log(f"{path}/distances", rr.Tensor(d[1][::-1], dim_names=["height", "azimuth"]))


def log_feature(rec: rr.RecordingStream | None, feature: np.ndarray) -> None:
    """The feature the filter compared at this frame: a volume descriptor (2 x 16 x 36) as
    its two images, any other (a bag of shape-context words) as a bar chart."""
    if rec is None:
        return
    f = np.asarray(feature, dtype=np.float32).ravel()
    if f.size == 2 * 16 * 36:
        log_volume_descriptor(rec, f)
    else:
        rec.log("features/words", rr.BarChart(f))


def log_selection_states(rec: rr.RecordingStream | None, names: Sequence[str]) -> None:
    """Once, static: one colour per model name on the selection lanes."""
    if rec is None:
        return
    colors = [MODEL_COLORS[k % len(MODEL_COLORS)] for k in range(len(names))]
    for path in ("selection/action", "selection/truth"):
        rec.log(path, rr.StateConfiguration(values=list(names), labels=list(names),
                                            colors=colors), static=True)


def log_state(rec: rr.RecordingStream | None, path: str, state: str) -> None:
    """A named state from this frame on (``StateChange``; log it when it changes)."""
    if rec is None:
        return
    rec.log(path, rr.StateChange(state=[state]))


def log_state_at(rec: rr.RecordingStream | None, path: str, states: Sequence[str],
                 i: int) -> None:
    """Frame ``i``'s state of the per-frame ``states`` (``log_state``), logged only where it
    changes (and on the first frame)."""
    if i == 0 or states[i] != states[i - 1]:
        log_state(rec, path, states[i])


def log_text(rec: rr.RecordingStream | None, path: str, text: str, level: str = "INFO") -> None:
    """One line of a text log."""
    if rec is None:
        return
    rec.log(path, rr.TextLog(text, level=level))


def log_description(rec: rr.RecordingStream | None, markdown: str) -> None:
    """Once, static: the recording's description (``description``, markdown)."""
    if rec is None:
        return
    rec.log("description", rr.TextDocument(markdown.strip(), media_type=rr.MediaType.MARKDOWN),
            static=True)


def log_latent(rec: rr.RecordingStream | None, action: str, X: np.ndarray,
               is_synthetic: np.ndarray, seq_lengths: Sequence[int], color_index: int = 0,
               variance: np.ndarray | None = None) -> None:
    """A model's training latents (first 3 dims): real frames as a trajectory, path samples
    in another colour, the observation variance as point size when given."""
    if rec is None:
        return
    X3 = np.asarray(X, np.float32)[:, :3]
    is_syn = np.asarray(is_synthetic, bool)
    color = MODEL_COLORS[color_index % len(MODEL_COLORS)]
    strips, start = [], 0
    for n in seq_lengths:
        seg = slice(start, start + n)
        if not is_syn[seg].any():
            strips.append(X3[seg])
        start += n
    radii = 0.02 if variance is None else 0.01 + 0.05 * np.asarray(variance, np.float32)
    rec.log(f"models/{action}/latent", rr.LineStrips3D(strips, colors=color, radii=0.005),
            static=True)
    rec.log(f"models/{action}/latent/samples",
            rr.Points3D(X3[~is_syn], colors=color,
                        radii=radii if np.isscalar(radii) else radii[~is_syn]), static=True)
    if is_syn.any():
        rec.log(f"models/{action}/paths",
                rr.Points3D(X3[is_syn], colors=(255, 0, 255),
                            radii=radii if np.isscalar(radii) else radii[is_syn]), static=True)


def log_particles(rec: rr.RecordingStream | None, action: str, particles: np.ndarray,
                  weights: np.ndarray, selected: bool) -> None:
    """The particles in one model's latent space; the selected model's drawn larger."""
    if rec is None:
        return
    p = np.asarray(particles, np.float32)[:, :3]
    w = np.asarray(weights, np.float64)
    w = w / w.max() if len(w) and w.max() > 0 else np.zeros(len(p))
    base = 0.03 if selected else 0.015
    colors = np.where(w[:, None] > 0.5, [255, 60, 60], [250, 200, 60] if selected else [160, 160, 160])
    rec.log(f"models/{action}/particles",
            rr.Points3D(p, radii=base * (0.5 + w).astype(np.float32), colors=colors.astype(np.uint8)))


def camera_view(name: str) -> rrb.Spatial2DView:
    """A camera's image and silhouette with the 3D skeletons and hull surface drawn through
    its Pinhole (rerun projects 3D entities into a 2D view whose origin is a pinhole)."""
    return rrb.Spatial2DView(origin=f"world/cameras/{name}", name=name,
                             contents=["$origin/**", "/world/skeleton/**", "/world/hull/surface"])


def _selection_view() -> rrb.StateTimelineView:
    """The selected action above the true one, as named states over time."""
    return rrb.StateTimelineView(origin="selection", name="selected action",
                                 contents=["/selection/action", "/selection/truth"])


def default_blueprint(camera_names: Sequence[str], actions: Sequence[str] = (),
                      series: Sequence[str] = ("metrics",), features: bool = False,
                      selection: bool = False) -> rrb.Blueprint:
    """The studio in 3D (hull surface and skeletons; the solid hull hidden, toggled in the
    blueprint panel), the camera grid, and below: the latent spaces with their particles,
    the feature images, the time series, the selected action and the description."""
    studio = rrb.Spatial3DView(origin="world", name="studio",
                               overrides={"world/hull/solid": rrb.EntityBehavior(visible=False)})
    top = [studio]
    if camera_names:
        top.append(rrb.Grid(*[camera_view(c) for c in camera_names], name="cameras"))
    bottom = []
    if actions:
        bottom.append(rrb.Horizontal(
            *[rrb.Spatial3DView(origin=f"models/{a}", name=f"latent {a}") for a in actions],
            name="latent spaces"))
    if features:
        bottom.append(rrb.Vertical(
            rrb.TensorView(origin="features/volume/counts", name="feature: counts"),
            rrb.TensorView(origin="features/volume/distances", name="feature: distances"),
            name="feature"))
    side = [rrb.TimeSeriesView(origin=s, name=s) for s in series]
    if selection:
        side.append(_selection_view())
        side.append(rrb.TextLogView(origin="selection/log", name="per frame"))
    side.append(rrb.TextDocumentView(origin="description", name="about"))
    bottom.append(rrb.Tabs(*side, name="plots"))
    return rrb.Blueprint(rrb.Vertical(rrb.Horizontal(*top), rrb.Horizontal(*bottom),
                                      row_shares=[3, 2]), collapse_panels=True)


def plots_blueprint(series: str, selection: bool = False) -> rrb.Blueprint:
    """Plots only (a recording with nothing in 3D, e.g. ``evaluate --budget --rrd``): the
    time series under ``series``, the selected and true action, and the description."""
    views = [rrb.TimeSeriesView(origin=series, name=series)]
    if selection:
        views.append(_selection_view())
    views.append(rrb.TextDocumentView(origin="description", name="about"))
    shares = [3, *([1] if selection else []), 2]
    return rrb.Blueprint(rrb.Vertical(*views, row_shares=shares), collapse_panels=True)


def summarize_rrd(path: str | Path) -> dict[str, dict[str, int]]:
    """Per entity path of a recording: number of rows per archetype component.

    Returns ``{entity: {"static": rows, "temporal": rows, "<Archetype>": rows, ...}}``; used
    by the tests to read a recording back and by ``hulltrack`` to report what it wrote.
    """
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, int]] = {}
    for chunk in RrdReader(str(path)).stream():
        ent = out.setdefault(str(chunk.entity_path), {"static": 0, "temporal": 0})
        ent["static" if chunk.is_static else "temporal"] += chunk.num_rows
        archetypes = {n.split(":")[0] for n in chunk.to_record_batch().schema.names if ":" in n}
        for arch in archetypes:
            ent[arch] = ent.get(arch, 0) + chunk.num_rows
    return out


def summarize_blueprint(path: str | Path) -> list[dict[str, str | list[str]]]:
    """The views of a recording's default blueprint: per view its ``kind`` (rerun's class
    identifier: "3D", "2D", "TimeSeries", "StateTimeline", "Tensor", "TextLog",
    "TextDocument"), ``name``, ``origin`` and ``contents`` (the query lines)."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    views: dict[str, dict] = {}
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            ent = str(chunk.entity_path)
            if not ent.startswith("/view/"):
                continue
            vid = ent.split("/")[2]
            view = views.setdefault(vid, {"kind": "", "name": "", "origin": "", "contents": []})
            batch = chunk.to_record_batch()
            cols = {n: batch.column(n).to_pylist() for n in batch.schema.names if ":" in n}
            for col, key in (("ViewBlueprint:class_identifier", "kind"),
                             ("ViewBlueprint:display_name", "name"),
                             ("ViewBlueprint:space_origin", "origin")):
                if col in cols and cols[col][-1]:
                    view[key] = str(cols[col][-1][0])
            if "ViewContents:query" in cols and cols["ViewContents:query"][-1]:
                view["contents"] = [str(q) for q in cols["ViewContents:query"][-1]]
    return list(views.values())


def timelines(path: str | Path) -> set[str]:
    """The timelines of a recording's temporal data."""
    from rerun.chunk import RrdReader

    return {t for chunk in RrdReader(str(path)).stream() for t in chunk.timeline_names}


def log_points(rec: rr.RecordingStream | None, path: str, points: np.ndarray,
               radius: float = 0.0075) -> None:
    """A point set (e.g. interpolated voxels of a synthesized path frame), coloured by height."""
    if rec is None:
        return
    pts = np.asarray(points, np.float32).reshape(-1, 3)
    rec.log(path, rr.Points3D(pts, radii=radius, colors=height_colors(pts[:, 2]) if len(pts) else None))

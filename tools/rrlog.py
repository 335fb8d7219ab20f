"""Rerun logging: one small ``log_*`` function per kind of thing, and the default blueprint.

One recording per command run (DESIGN.md). Entity paths::

    world/cameras/<cam>              static Transform3D + Pinhole
    world/cameras/<cam>/image        RGB frame
    world/cameras/<cam>/silhouette   segmentation image
    world/hull                       occupied voxels (boxes of the voxel size)
    world/hull/surface               surface voxels, coloured by height
    world/skeleton/truth|estimate    joints and bones
    features/volume/{counts,distances}
    models/<action>/latent|paths|particles|variance
    metrics/...                      time series

Timelines: ``frame`` (sequence) and ``time`` (seconds).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from hulltrack.motion.skeleton import BONES
from hulltrack.recon.camera import Camera
from hulltrack.tools.io.atomic import atomic_path

APP_ID = "hulltrack"
TRUTH_COLOR = (40, 200, 80)
ESTIMATE_COLOR = (230, 60, 50)
# one colour per action model, cycled
MODEL_COLORS = np.array(
    [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
     (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)],
    dtype=np.uint8,
)


@contextlib.contextmanager
def recording(path: str | Path | None, blueprint: rrb.Blueprint | None = None,
              name: str = APP_ID) -> Iterator[rr.RecordingStream | None]:
    """A recording saved to ``path``, written to a temp file and renamed when the block ends
    (``atomic.atomic_path``; on an exception nothing is left behind).

    Yields None when ``path`` is None, so callers can pass ``rec`` to the ``log_*`` functions
    unconditionally (they do nothing on None).
    """
    if path is None:
        yield None
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(APP_ID)
        rec.save(tmp, default_blueprint=blueprint)
        rec.send_recording_name(name)
        try:
            yield rec
        except BaseException:
            # let go of the temp file before atomic_path removes it
            with contextlib.suppress(Exception):
                rec.disconnect()
            raise
        rec.flush()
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
               jpeg_quality: int | None = 85) -> None:
    """RGB frames per camera (JPEG-compressed by default to keep recordings small)."""
    if rec is None:
        return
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


def log_skeleton(rec: rr.RecordingStream | None, which: str, joints: np.ndarray,
                 color: tuple[int, int, int] | None = None) -> None:
    """17 joints and their bones under ``world/skeleton/<which>``."""
    if rec is None:
        return
    color = color or (TRUTH_COLOR if which == "truth" else ESTIMATE_COLOR)
    joints = np.asarray(joints, dtype=np.float32)
    rec.log(f"world/skeleton/{which}", rr.Points3D(joints, radii=0.02, colors=color))
    strips = [[joints[p], joints[c]] for p, c in BONES]
    rec.log(f"world/skeleton/{which}/bones", rr.LineStrips3D(strips, radii=0.01, colors=color))


def height_colors(z: np.ndarray) -> np.ndarray:
    """(N,) heights -> (N, 3) uint8 colours on a blue-to-yellow ramp."""
    z = np.asarray(z, dtype=np.float64)
    t = (z - z.min()) / max(float(np.ptp(z)), 1e-9) if len(z) else z
    lo, hi = np.array([40, 60, 200.0]), np.array([250, 220, 40.0])
    return (lo + t[:, None] * (hi - lo)).astype(np.uint8)


def log_hull(rec: rr.RecordingStream | None, body_points: np.ndarray,
             surface_points: np.ndarray, voxel: float) -> None:
    """The hull as boxes of the voxel size, and its surface voxels coloured by height."""
    if rec is None:
        return
    half = np.full(3, voxel / 2, dtype=np.float32)
    rec.log("world/hull", rr.Boxes3D(centers=np.asarray(body_points, np.float32),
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


def default_blueprint(camera_names: Sequence[str], actions: Sequence[str] = (),
                      series: Sequence[str] = ("metrics",)) -> rrb.Blueprint:
    """3D view (hull and skeletons), the camera grid, the latent spaces and the time series."""
    cams = [rrb.Spatial2DView(origin=f"world/cameras/{c}", name=c) for c in camera_names]
    top = [rrb.Spatial3DView(origin="world", name="studio")]
    if cams:
        top.append(rrb.Grid(*cams, name="cameras"))
    bottom = [rrb.TimeSeriesView(origin=s, name=s) for s in series]
    if actions:
        bottom.insert(0, rrb.Horizontal(
            *[rrb.Spatial3DView(origin=f"models/{a}", name=f"latent {a}") for a in actions],
            name="latent spaces"))
    return rrb.Blueprint(rrb.Vertical(rrb.Horizontal(*top), rrb.Horizontal(*bottom),
                                      row_shares=[3, 2]), collapse_panels=True)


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


def log_joints_2d(rec: rr.RecordingStream | None, cameras: Sequence[Camera],
                  truth: np.ndarray | None, estimate: np.ndarray) -> None:
    """True (None: no truth) and estimated joints projected over every camera's image."""
    if rec is None:
        return
    for cam in cameras:
        for which, joints, color in (("truth", truth, TRUTH_COLOR),
                                     ("estimate", estimate, ESTIMATE_COLOR)):
            if joints is None:
                continue
            uv = cam.project(np.asarray(joints))[0].astype(np.float32)
            rec.log(f"world/cameras/{cam.name}/joints/{which}",
                    rr.LineStrips2D([[uv[p], uv[c]] for p, c in BONES], colors=color, radii=1.5))


def log_points(rec: rr.RecordingStream | None, path: str, points: np.ndarray,
               radius: float = 0.0075) -> None:
    """A point set (e.g. interpolated voxels of a synthesized path frame), coloured by height."""
    if rec is None:
        return
    pts = np.asarray(points, np.float32).reshape(-1, 3)
    rec.log(path, rr.Points3D(pts, radii=radius, colors=height_colors(pts[:, 2]) if len(pts) else None))

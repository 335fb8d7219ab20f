"""The rerun recordings of the stages, built from rrlog's small ``log_*`` functions.

``ReconstructRecording`` and ``DescribeRecording`` observe a stage's per-frame results (and a
cached result's replayed ones: what they need and the replay lacks, the images and the
silhouettes, they read from the capture and the cache entry). ``log_capture``, ``log_bank``
and ``log_track`` record a finished thing: a capture on disk, a trained bank, a track. Entity
paths are those of rrlog's module docstring.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import torch

from hulltrack.motion.skeleton import forward_kinematics, heading, remove_heading
from hulltrack.recon.hull import Grid
from hulltrack.tools import rrlog
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.io.hulls import HullSet
from hulltrack.tools.io.silhouettes import load_silhouette
from hulltrack.tools.observers import Observer
from hulltrack.tools.progress import bar
from hulltrack.tools.stages import FeatureFrame, HullFrame
from hulltrack.tracker.metrics import pose_error

__all__ = ["DescribeRecording", "ReconstructRecording", "log_bank", "log_capture", "log_models",
           "log_track"]


class _Recording(Observer):
    """An observer that owns one rerun recording, committed when the stage completes."""

    replays = True

    def __init__(self, rrd: Path, blueprint, name: str) -> None:
        self.rrd, self.blueprint, self.name = Path(rrd), blueprint, name
        self._stack: ExitStack | None = None
        self.rec = None

    def start(self, total: int | None) -> None:
        self._stack = ExitStack()
        self.rec = self._stack.enter_context(rrlog.recording(self.rrd, self.blueprint, self.name))
        self.begin()

    def begin(self) -> None:
        """Static entities, logged once before the first frame."""

    def finish(self) -> None:
        self._stack.close()

    def abort(self, exc: BaseException) -> None:
        # the recording's context sees the exception and drops its temp file
        self._stack.__exit__(type(exc), exc, exc.__traceback__)


class ReconstructRecording(_Recording):
    """Per frame: the images, the silhouettes, the hull, its voxel counts and (with mocap) the
    true skeleton; the cameras once. Skipped frames are left out."""

    def __init__(self, rrd: Path, cap: Capture, grid: Grid, silhouettes: Path) -> None:
        super().__init__(rrd, rrlog.default_blueprint(cap.camera_names, series=("metrics",)),
                         f"reconstruct {Path(cap.root).name}")
        self.cap, self.silhouettes = cap, Path(silhouettes)
        self.grid = HullSet.empty(grid.origin, grid.voxel, grid.shape)
        motion = cap.motion()
        self.truth = motion.positions() if motion is not None else None

    def begin(self) -> None:
        rrlog.log_cameras(self.rec, self.cap.cameras)

    def frame(self, item: HullFrame) -> None:
        if item.error is not None:
            return
        i, rec = item.index, self.rec
        images = item.images if item.images is not None else self.cap.frame(i)
        masks = item.masks if item.masks is not None else {
            n: load_silhouette(self.silhouettes, i, n) for n in self.cap.camera_names}
        rrlog.set_frame(rec, i, self.cap.fps)
        rrlog.log_images(rec, images)
        rrlog.log_silhouettes(rec, masks)
        rrlog.log_hull(rec, self.grid.points(item.body), self.grid.points(item.surface),
                       self.grid.voxel)
        rrlog.log_scalar(rec, "metrics/voxels/body", len(item.body))
        rrlog.log_scalar(rec, "metrics/voxels/surface", len(item.surface))
        if self.truth is not None:
            rrlog.log_skeleton(rec, "truth", self.truth[i])


class DescribeRecording(_Recording):
    """Per frame: the volume descriptor as two images (shape contexts are not drawn)."""

    def __init__(self, rrd: Path, cap: Capture) -> None:
        super().__init__(rrd, rrlog.default_blueprint(cap.camera_names),
                         f"describe {Path(cap.root).name}")
        self.fps = cap.fps

    def frame(self, item: FeatureFrame) -> None:
        if item.values is not None:
            rrlog.set_frame(self.rec, item.index, self.fps)
            rrlog.log_volume_descriptor(self.rec, item.values)


def log_capture(cap: Capture, rrd: Path, progress: bool = True) -> None:
    """A capture as it is on disk: cameras, images, exact silhouettes (if any), mocap."""
    names = cap.camera_names
    motion = cap.motion()
    positions = motion.positions() if motion is not None else None
    with rrlog.recording(rrd, rrlog.default_blueprint(names),
                         name=f"capture {Path(cap.root).name}") as rec:
        rrlog.log_cameras(rec, cap.cameras)
        b = bar("log", cap.n_frames, enabled=progress)
        for i, images in cap.frames():
            rrlog.set_frame(rec, i, cap.fps)
            rrlog.log_images(rec, images)
            truth = {n: cap.true_silhouette(i, n) for n in names}
            rrlog.log_silhouettes(rec, {n: m for n, m in truth.items() if m is not None})
            if positions is not None:
                rrlog.log_skeleton(rec, "truth", positions[i])
            b.update()
        b.close()


def log_models(rec, bank) -> None:
    """Every model's training latents, path samples and variance (static)."""
    for k, m in enumerate(bank.models):
        X = m.gpdm.X.detach().cpu().numpy()
        with torch.no_grad():
            var = np.asarray(m.gpdm.variance(torch.as_tensor(X)))
        rrlog.log_latent(rec, m.name, X, m.sample_is_synthetic, m.gpdm.seq_lengths, k, var)


def log_bank(bank, rrd: Path, interpolated: Sequence[tuple] = ()) -> None:
    """Each model's latent trajectory, its path samples and its variance; and the
    interpolated surface voxels of every synthesized path frame (timeline ``path_frame``,
    under ``paths/<source>-<target>/<i>-<j>``), from (source, target, i, j, surfaces)."""
    names = [m.name for m in bank.models]
    with rrlog.recording(rrd, rrlog.default_blueprint([], names), name="bank") as rec:
        log_models(rec, bank)
        for source, target, i, j, surfaces in interpolated:
            for row, pts in enumerate(surfaces):
                rec.set_time("path_frame", sequence=row)
                rrlog.log_points(rec, f"paths/{source}-{target}/{i}-{j}", pts)


def log_track(cap: Capture, bank, result, hulls: HullSet, rrd: Path,
              compare: Sequence = (), progress: bool = True, world=None) -> None:
    """A track in the studio: images, hull, true and estimated skeletons (3D and over the
    images), particles in every model's latent space with the selected model highlighted,
    and the per-frame errors of this and the ``compare`` tracks (TrackResults of the same
    capture). Without mocap the estimate is drawn where ``world`` (the track's
    ``WorldTrack``) puts it, and there is no truth and no error curve."""
    truth = cap.motion()
    if truth is None and world is None:
        raise ValueError(f"{cap.root}: no mocap ground truth (mocap/motion.npz) and no world "
                         "track to place the estimate")
    curves = {} if truth is None else {
        r.method: pose_error(truth.skeleton, r.poses, truth.poses).per_frame_mm
        for r in (result, *compare)}
    names = cap.camera_names
    if truth is None:
        true_world = None
        est_world = world.positions(result.poses)
    else:
        true_world = truth.positions()
        # the estimate drawn at the truth's root and heading: the error is root-relative and
        # heading-free, and this puts the two skeletons where the reader compares them
        est_world = forward_kinematics(truth.skeleton,
                                       remove_heading(result.poses, yaw=-heading(truth.poses)),
                                       truth.root)
    models = [m.name for m in bank.models]
    blueprint = rrlog.default_blueprint(names, models, series=("metrics",))
    with rrlog.recording(rrd, blueprint, name=f"track {result.method} {Path(cap.root).name}") as rec:
        rrlog.log_cameras(rec, cap.cameras)
        log_models(rec, bank)
        b = bar("log", result.n_frames, enabled=progress)
        for i in range(result.n_frames):
            rrlog.set_frame(rec, i, cap.fps)
            rrlog.log_images(rec, cap.frame(i))
            rrlog.log_hull(rec, hulls.body_points(i), hulls.surface_points(i), hulls.voxel)
            if true_world is not None:
                rrlog.log_skeleton(rec, "truth", true_world[i])
            rrlog.log_skeleton(rec, "estimate", est_world[i])
            rrlog.log_joints_2d(rec, cap.cameras, None if true_world is None else true_world[i],
                                est_world[i])
            if result.particles is not None:
                logc = result.particle_logc[i].astype(np.float64)
                finite = np.isfinite(logc)
                # relative likelihoods; 0 for particles without evidence (and never NaN)
                rel = np.zeros_like(logc)
                if finite.any():
                    rel[finite] = np.exp(logc[finite] - logc[finite].max())
                for k, name in enumerate(models):
                    sel = result.particle_model[i] == k
                    rrlog.log_particles(rec, name, result.particles[i][sel], rel[sel],
                                        selected=(k == int(result.selected[i])))
            for method, curve in curves.items():
                rrlog.log_scalar(rec, f"metrics/error_mm/{method}", curve[i])
            rrlog.log_scalar(rec, "metrics/selected_model", int(result.selected[i]))
            b.update()
        b.close()

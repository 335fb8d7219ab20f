"""The rerun recordings of the stages, built from rrlog's small ``log_*`` functions.

``ReconstructRecording`` and ``DescribeRecording`` observe a stage's per-frame results (and a
cached result's replayed ones: what they need and the replay lacks, the images and the
silhouettes, they read from the capture and the cache entry). ``log_capture``, ``log_bank``
and ``log_track`` record a finished thing: a capture on disk, a trained bank, a track. Entity
paths are those of rrlog's module docstring.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import torch

from hulltrack.motion.procedural import body_skeleton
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

__all__ = ["DescribeRecording", "ReconstructRecording", "describe_track", "estimate_world",
           "log_bank", "log_budget",
           "log_capture", "log_models", "log_track", "track_frame_images"]

log = logging.getLogger(__name__)

_HOW_TO_READ = """
## How to read it
- **Timelines**: `frame` (the capture's frame index) and `time` (seconds). Scrub the time
  panel; every view shows that frame.
- **studio** (3D): the hull's surface voxels coloured by height. The solid hull
  (`world/hull/solid`) is hidden; tick it in the blueprint panel to see the occupied voxels.
  Skeletons: green = ground truth, red = estimate; hover a joint for its name.
- **cameras**: each camera's image with its silhouette (blue), and the 3D skeletons and hull
  surface drawn through the camera's calibration (its Pinhole), not 2D copies.
  {images}
"""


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
        rrlog.log_annotations(self.rec)
        rrlog.log_description(self.rec, f"""
# Reconstruction of `{Path(self.cap.root).name}`
{self.cap.n_frames} frames, {len(self.cap.camera_names)} cameras. Per frame: the silhouettes
carved, the visual hull (voxel {1000 * self.grid.voxel:.0f} mm), its voxel counts
(`metrics/voxels`){" and the true skeleton (mocap)" if self.truth is not None else ""}.
""" + _HOW_TO_READ.format(images=_images_note()))

    def frame(self, item: HullFrame) -> None:
        if item.error is not None:
            return
        i, rec = item.index, self.rec
        rrlog.set_frame(rec, i, self.cap.fps)
        if rrlog.current_options().images_at(i):
            images = item.images if item.images is not None else self.cap.frame(i)
            masks = item.masks if item.masks is not None else {
                n: load_silhouette(self.silhouettes, i, n) for n in self.cap.camera_names}
            rrlog.log_images(rec, images)
            rrlog.log_silhouettes(rec, masks)
        rrlog.log_hull(rec, self.grid.points(item.body), self.grid.points(item.surface),
                       self.grid.voxel, solid=rrlog.current_options().images_at(i))
        rrlog.log_scalar(rec, "metrics/voxels/body", len(item.body))
        rrlog.log_scalar(rec, "metrics/voxels/surface", len(item.surface))
        if self.truth is not None:
            rrlog.log_skeleton(rec, "truth", self.truth[i])


class DescribeRecording(_Recording):
    """Per frame: the volume descriptor as two images (shape contexts are not drawn)."""

    def __init__(self, rrd: Path, cap: Capture) -> None:
        super().__init__(rrd, rrlog.default_blueprint([], features=True),
                         f"describe {Path(cap.root).name}")
        self.fps, self.name = cap.fps, Path(cap.root).name

    def begin(self) -> None:
        rrlog.log_description(self.rec, f"""
# Features of `{self.name}`
Per frame (timeline `frame`): the volume descriptor (Sec. 5.1) as two 16 x 36 images, height
bins by azimuth bins: `features/volume/counts` (voxels per bin) and
`features/volume/distances` (their mean distance from the axis). Shape contexts are not drawn.
""")

    def frame(self, item: FeatureFrame) -> None:
        if item.values is not None:
            rrlog.set_frame(self.rec, item.index, self.fps)
            rrlog.log_volume_descriptor(self.rec, item.values)


def log_capture(cap: Capture, rrd: Path, progress: bool = True) -> None:
    """A capture as it is on disk: cameras, images, exact silhouettes (if any), mocap."""
    names = cap.camera_names
    motion = cap.motion()
    positions = motion.positions() if motion is not None else None
    opts = rrlog.current_options()
    with rrlog.recording(rrd, rrlog.default_blueprint(names),
                         name=f"capture {Path(cap.root).name}") as rec:
        rrlog.log_cameras(rec, cap.cameras)
        rrlog.log_annotations(rec)
        rrlog.log_description(rec, f"""
# Capture `{Path(cap.root).name}`
{cap.n_frames} frames at {cap.fps:g} fps, {len(names)} cameras: the images as stored, the exact
silhouettes (synthetic captures only){" and the mocap skeleton" if positions is not None else ""}.
""" + _HOW_TO_READ.format(images=_images_note()))
        b = bar("log", cap.n_frames, enabled=progress)
        for i in range(cap.n_frames):
            rrlog.set_frame(rec, i, cap.fps)
            if opts.images_at(i):
                rrlog.log_images(rec, cap.frame(i))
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
        rrlog.log_description(rec, f"""
# Model bank ({bank.kind}, {bank.feature_type})
Models {', '.join(f"`{n}`" for n in names)}. Static: each model's latent space
(`models/<name>/latent`, first 3 dimensions; the training frames as a trajectory, point size the
observation variance) and its synthesized path samples (`models/<name>/paths`, magenta).
Timeline `path_frame`: the interpolated surface voxels of every synthesized path frame
(`paths/<source>-<target>/<i>-<j>`).
""")
        log_models(rec, bank)
        for source, target, i, j, surfaces in interpolated:
            for row, pts in enumerate(surfaces):
                rec.set_time("path_frame", sequence=row)
                rrlog.log_points(rec, f"paths/{source}-{target}/{i}-{j}", pts)


def _images_note() -> str:
    every = rrlog.current_options().images_every
    if every == 0:
        return "This recording holds no camera images (`--rrd-images 0`)."
    if every == 1:
        return "Every frame carries its camera images."
    return (f"Camera images, silhouettes and the solid hull are on every {every}th frame "
            f"(`--rrd-images {every}`; 1 for all); between them a view keeps the last ones.")


def describe_track(result, models: Sequence[str], has_truth: bool, compare: Sequence[str],
                   capture: str) -> str:
    """The markdown of a track recording's ``description``."""
    errors = ("- **metrics/error_mm/<method>**: per-frame RMS joint error (mm, root-relative) "
              f"of {', '.join([result.method, *compare])} against the mocap.\n"
              if has_truth else
              "- No ground truth: the capture has no mocap, so no error is shown; the "
              "estimate stands where the track's world motion puts it (root from the hulls, "
              "the tracked heading).\n")
    return f"""
# Track {result.method} of `{capture}`
{result.n_frames} frames, models {', '.join(f"`{m}`" for m in models)}. Per frame:
- **feature**: the 16 x 36 volume descriptor images the filter compared (Eq. 1).
- **latent spaces**: each model's training latents (first 3 dimensions, path samples in
  magenta) and its particles; the selected model's particles are larger, the most likely red.
- **selected action**: the model holding most particles (`selection/action`), above the true
  action when the capture has labels (`selection/truth`); `selection/log` says it per frame.
{errors}""" + _HOW_TO_READ.format(images=_images_note())


def estimate_world(result, truth, hulls: HullSet, world=None) -> np.ndarray:
    """(T, 17, 3) the estimate where the reader compares it: at the truth's root and heading
    (the error is root-relative and heading-free); without truth where ``world`` (the track's
    ``WorldTrack``: root from the hulls, tracked heading, the subject's skeleton) puts it;
    with neither on a generic skeleton at the hull's centre (its mean voxel), facing as the
    model's training clips."""
    if truth is not None:
        return forward_kinematics(truth.skeleton,
                                  remove_heading(result.poses, yaw=-heading(truth.poses)),
                                  truth.root)
    if world is not None:
        return world.positions(result.poses)
    centres = np.array([pts.mean(axis=0) if len(pts) else np.zeros(3)
                        for pts in (hulls.body_points(i) for i in range(result.n_frames))])
    return forward_kinematics(body_skeleton(), result.poses, centres)


def track_frame_images(cap: Capture, i: int, silhouettes: Path | None) -> tuple[dict, dict]:
    """The images of frame ``i`` and their silhouettes: the carved ones in ``silhouettes``
    (the hull's cache entry) when there, else the capture's exact ones, else none."""
    images = cap.frame(i)
    masks = {}
    for n in cap.camera_names:
        m = None
        if silhouettes is not None:
            try:
                m = load_silhouette(silhouettes, i, n)
            except (FileNotFoundError, ValueError):
                m = None
        if m is None:
            m = cap.true_silhouette(i, n)
        if m is not None:
            masks[n] = m
    return images, masks


def log_budget(budget: dict, rrd: Path, fps: float, name: str,
               selected: Sequence[str] | None = None,
               labels: Sequence[str] | None = None) -> None:
    """A track's error budget (``tracker.budget.track_budget``, ``evaluate --budget --rrd``)
    frame by frame: its four figures as time series (``metrics/budget_mm/<figure>``; the
    frames it leaves out are not logged), the selected and the true action, and its summary
    as the description."""
    from hulltrack.tracker.budget import BUDGET_FIGURES, budget_summary

    per = budget["per_frame_mm"]
    blueprint = rrlog.plots_blueprint("metrics/budget_mm", selection=selected is not None)
    with rrlog.recording(rrd, blueprint, name=f"budget {name}") as rec:
        summary = "\n".join(f"    {line.strip()}" for line in budget_summary(budget))
        rrlog.log_description(rec, f"""
# Error budget of `{name}`
Per frame (`metrics/budget_mm/<figure>`, mm): the nearest of the bank's training poses, the
bank's model floor (the nearest pose its models express), the feature optimum (the pose the
frame's features alone point to) and the track. Between the floor and the optimum lies what
the features cannot tell apart; between the optimum and the track what the filter adds or
loses.

{summary}
""")
        if selected is not None:
            rrlog.log_selection_states(rec, list(dict.fromkeys([*selected, *(labels or [])])))
        for i in range(len(per["track"])):
            rrlog.set_frame(rec, i, fps)
            for k in BUDGET_FIGURES:
                if np.isfinite(per[k][i]):
                    rrlog.log_scalar(rec, f"metrics/budget_mm/{k}", per[k][i])
            if selected is not None:
                rrlog.log_state_at(rec, "selection/action", selected, i)
            if labels is not None:
                rrlog.log_state_at(rec, "selection/truth", labels, i)


def log_track(cap: Capture, bank, result, hulls: HullSet, rrd: Path,
              compare: Sequence = (), progress: bool = True, world=None, *,
              features: np.ndarray | None = None, silhouettes: Path | None = None) -> None:
    """A track in the studio, per frame: the images with their silhouettes (every n-th frame,
    ``rrlog.RecordingOptions``), the hull, the feature the filter compared (``features``,
    (T, F) as given to ``track``), the true (if any) and estimated skeletons (drawn over the
    images through the pinholes), the particles in every model's latent space, the selected
    action, and, when the capture has mocap, the per-frame errors of this and the ``compare``
    tracks (TrackResults of the same capture). A capture without mocap records all but the
    errors and the true skeleton; its estimate is drawn where ``world`` (the track's
    ``WorldTrack``) puts it (``estimate_world``)."""
    truth = cap.motion()
    curves = ({r.method: pose_error(truth.skeleton, r.poses, truth.poses).per_frame_mm
               for r in (result, *compare)} if truth is not None else {})
    labels = cap.labels or (truth.labels if truth is not None else None)
    names = cap.camera_names
    true_world = truth.positions() if truth is not None else None
    est_world = estimate_world(result, truth, hulls, world)
    models = [m.name for m in bank.models]
    opts = rrlog.current_options()
    blueprint = rrlog.default_blueprint(names, models, series=("metrics",),
                                        features=features is not None, selection=True)
    with rrlog.recording(rrd, blueprint, name=f"track {result.method} {Path(cap.root).name}") as rec:
        rrlog.log_cameras(rec, cap.cameras)
        rrlog.log_annotations(rec)
        rrlog.log_selection_states(rec, list(dict.fromkeys([*models, *bank.actions])))
        rrlog.log_description(rec, describe_track(result, models, truth is not None,
                                                  [r.method for r in compare],
                                                  Path(cap.root).name))
        log_models(rec, bank)
        b = bar("log", result.n_frames, enabled=progress)
        for i in range(result.n_frames):
            rrlog.set_frame(rec, i, cap.fps)
            if opts.images_at(i):
                images, masks = track_frame_images(cap, i, silhouettes)
                rrlog.log_images(rec, images)
                rrlog.log_silhouettes(rec, masks)
            rrlog.log_hull(rec, hulls.body_points(i), hulls.surface_points(i), hulls.voxel,
                           solid=opts.images_at(i))
            if features is not None:
                rrlog.log_feature(rec, features[i])
            if true_world is not None:
                rrlog.log_skeleton(rec, "truth", true_world[i])
            rrlog.log_skeleton(rec, "estimate", est_world[i])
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
            chosen = result.selected_action[i]
            rrlog.log_state_at(rec, "selection/action", result.selected_action, i)
            if labels is not None:
                rrlog.log_state_at(rec, "selection/truth", labels, i)
            line = f"frame {i}: {chosen}"
            if labels is not None:
                line += f" (true: {labels[i]})"
            if result.method in curves:
                line += f", error {curves[result.method][i]:.0f} mm"
            if result.respread[i]:
                line += ", particles re-spread"
            rrlog.log_text(rec, "selection/log", line,
                           level="WARN" if labels is not None and labels[i] != chosen else "INFO")
            b.update()
        b.close()

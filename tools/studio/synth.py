"""Synthesize a studio capture of any canonical Motion (mocap clip or procedural motion).

The motion is placed in the studio, the subject's body (``body.BodyModel``) is posed and
rendered from every camera (``render.StudioRenderer``), and the capture directory is written
atomically (``tools.io.capture.CaptureWriter``) with the background plates, the exact silhouettes
and the placed Motion as mocap ground truth, so that the rest of the pipeline cannot tell it
from a real capture (except by the extra ground truth).
"""

from __future__ import annotations

import logging
from dataclasses import asdict
from pathlib import Path

import numpy as np

from hulltrack.motion.skeleton import Motion, heading, remove_heading
from hulltrack.recon.camera import Camera, ring_rig
from hulltrack.tools.io.atomic import OutputExistsError, sweep_stale
from hulltrack.tools.io.capture import CaptureWriter
from hulltrack.tools.progress import iterate
from hulltrack.tools.studio.body import BodyModel, BodyShape
from hulltrack.tools.studio.render import StudioConfig, StudioRenderer
from hulltrack.tools.studio.rig import BODY_PAD, RIGS, body_corners, fit_ring_rig, view_margin

log = logging.getLogger(__name__)

PLACEMENTS = ("treadmill", "world")
# how a capture's frames are stored (``synth --frames-as``): the CaptureWriter ``video`` suffix.
# png: lossless, one file per frame; lossless-video: one FFV1 .avi per camera (lossless,
# about as large as PNG); video: one MPEG-4 (mp4v) .mp4 per camera (lossy, about 1/30 the size;
# README "Storage" has what it does to the silhouettes and the track: bench/storage.py)
FRAME_STORAGE = {"png": None, "lossless-video": ".avi", "video": ".mp4"}


def mean_heading(poses: np.ndarray) -> float:
    """Circular mean of the pelvis heading over a clip (radians about world z)."""
    yaw = heading(poses)
    return float(np.arctan2(np.sin(yaw).mean(), np.cos(yaw).mean()))


def place_motion(motion: Motion, placement: str = "treadmill") -> Motion:
    """Place a motion in the capture volume.

    Parameters
    ----------
    motion : Motion
    placement : "treadmill" or "world"
        "treadmill": the horizontal root translation is removed (root x = y = 0, the volume's
        centre line; z, the vertical motion, is kept) and the clip's mean heading is rotated
        away, so the subject stays in the volume facing +x on average (per-frame turns about
        that mean remain). "world": the motion as recorded.

    Returns
    -------
    A new Motion (same skeleton, fps, name and labels).
    """
    if placement not in PLACEMENTS:
        raise ValueError(f"placement must be one of {PLACEMENTS}, got {placement!r}")
    if placement == "world" or len(motion) == 0:
        return Motion(motion.skeleton, motion.poses.copy(), motion.root.copy(), motion.fps,
                      motion.name, None if motion.labels is None else list(motion.labels))
    poses = remove_heading(motion.poses, mean_heading(motion.poses))
    root = motion.root.copy()
    root[:, :2] = 0.0
    return Motion(motion.skeleton, poses, root, motion.fps, motion.name,
                  None if motion.labels is None else list(motion.labels))


def studio_rig(clip: Motion, rig: str = "ring", n: int = 8,
               size: tuple[int, int] = (1024, 768)) -> list[Camera]:
    """The synthetic studio's cameras for a clip.

    Parameters
    ----------
    clip : the captured frames of the motion, as recorded (before ``place_motion``)
    rig : "ring": the standard ``ring_rig(n, size=size)`` (radius 4 m around the origin);
        "fit": ``rig.fit_ring_rig`` over the body's box (``rig.body_corners``) on every frame
        of the clip at both placements, the treadmill's and the world's. The fitted rig is
        then the same for a clip's two captures (the same views and image scale of the
        subject, so that they compare), and it sees the body on every frame of either.
    n : number of cameras
    size : image (width, height)

    Returns
    -------
    The cameras (cam0..cam{n-1}).
    """
    if rig not in RIGS:
        raise ValueError(f"rig must be one of {RIGS}, got {rig!r}")
    if rig == "ring":
        return ring_rig(n, size=tuple(size))
    corners = [body_corners(place_motion(clip, p)) for p in PLACEMENTS]
    return fit_ring_rig(np.concatenate(corners), n=n, size=size)


def warn_out_of_view(cameras: list[Camera], placed: Motion, where: str, first: int = 0) -> None:
    """Log a warning when the body's box (``rig.body_corners``) leaves a camera's image.

    A camera that does not see a voxel does not carve it (recon/hull.py): on those frames the
    hull is carved by fewer views and grows towards them ("the hull touches the volume's
    boundary" later). ``first``: the motion's frame index of ``placed``'s frame 0.
    """
    seen = view_margin(cameras, body_corners(placed)).min(axis=2) >= 0  # (cameras, frames)
    if seen.all():
        return
    frames = np.flatnonzero(~seen.all(axis=0)) + first
    names = [c.name for c, s in zip(cameras, seen) if not s.all()]
    log.warning("%s: the box around the subject's body (joints + %g m) leaves the image of "
                "camera(s) %s on %d of %d frames (%d-%d); the hull is carved by fewer views "
                "there: a rig fitted to the motion (synth --rig fit) sees it", where, BODY_PAD,
                ", ".join(names), len(frames), len(placed), frames[0], frames[-1])


def _frame_range(frames, n: int) -> range:
    if frames is None:
        return range(n)
    if isinstance(frames, slice):
        r = range(*frames.indices(n))
    elif isinstance(frames, range):
        r = frames
    else:
        start, stop = frames
        r = range(*slice(start, stop).indices(n))
    if r.step != 1:
        raise ValueError(f"frames must be a contiguous range, got step {r.step}")
    if len(r) == 0 or r.start < 0 or r.stop > n:
        raise ValueError(f"frames {frames} select no frame of the {n}-frame motion")
    return r


def synthesize_capture(
    motion: Motion,
    out_dir: str | Path,
    cameras: list[Camera] | None = None,
    size: tuple[int, int] = (1024, 768),
    fps: float = 30.0,
    frames: slice | range | tuple[int, int] | None = None,
    seed: int = 0,
    placement: str = "treadmill",
    progress: bool = True,
    *,
    body_shape: BodyShape | None = None,
    studio: StudioConfig | None = None,
    video: str | None = None,
    overwrite: bool = False,
    rig: str = "ring",
    n_cameras: int = 8,
) -> Path:
    """Render a motion in the synthetic studio and write it as a capture directory.

    Parameters
    ----------
    motion : Motion on the canonical skeleton; resampled to ``fps`` when its rate differs
    out_dir : the capture directory (must not exist unless ``overwrite``)
    cameras : the rig (given cameras keep their own sizes); default ``studio_rig(clip, rig,
        n_cameras, size)``
    size : (width, height) of the default rig
    fps : capture frame rate
    frames : which frames of the (resampled) motion to capture: a slice, range or (start, stop)
    seed : sensor-noise seed; frame f of the motion (its index before slicing) gets the same
        noise whether captured alone or within a longer range, so same seed, same frames
    placement : "treadmill" (default) or "world", see ``place_motion``; the mean heading is
        taken over the captured frames
    progress : show a progress bar (tools/progress.py)
    body_shape : girth and clothing of the subject's body (default ``BodyShape()``)
    studio : the studio, lights and sensor (default ``StudioConfig()``)
    video : None (PNG sequences) or ".avi" / ".mp4" (one video file per camera)
    overwrite : replace an existing capture (atomically, once the new one is complete)
    rig : the default rig (``studio_rig``): "ring" (the standard ring) or "fit" (a ring fitted
        to the captured frames of the clip, the same at either placement); only without
        ``cameras``. A warning says when the body leaves a camera's image.
    n_cameras : the number of cameras of the default rig

    Returns
    -------
    Path of the capture directory.
    """
    if rig not in RIGS:
        raise ValueError(f"rig must be one of {RIGS}, got {rig!r}")
    if cameras is not None and rig != "ring":
        raise ValueError(f"rig={rig!r} makes the cameras; give cameras or a rig, not both")
    out = Path(out_dir)
    sweep_stale(out.parent)  # the temp folders of a killed synth
    if out.exists() and not overwrite:
        raise OutputExistsError(f"{out}: exists already; choose another --out or remove it")
    if abs(motion.fps - fps) > 1e-9:
        from hulltrack.motion.resample import resample

        motion = resample(motion, fps)
    body_shape = BodyShape() if body_shape is None else body_shape
    studio = StudioConfig() if studio is None else studio
    span = _frame_range(frames, len(motion))
    clip = motion.slice(span.start, span.stop)
    placed = place_motion(clip, placement)
    cams = studio_rig(clip, rig, n_cameras, size) if cameras is None else list(cameras)
    warn_out_of_view(cams, placed, str(out), span.start)
    body = BodyModel(placed.skeleton, body_shape)
    renderer = StudioRenderer(cams, studio, seed=seed)
    meta = {
        "synthetic": {
            "source": motion.name,
            "frames": [span.start, span.stop],
            "placement": placement,
            "rig": "given" if cameras is not None else rig,
            "seed": int(seed),
            "studio": asdict(studio),
            "body": asdict(body_shape),
        },
    }
    if placement == "world":
        # the subject walks: tell the reconstruction where (joints plus a body's margin)
        pos = placed.positions()
        lo, hi = pos.reshape(-1, 3).min(axis=0) - 0.45, pos.reshape(-1, 3).max(axis=0) + 0.45
        lo[2], hi[2] = 0.0, max(hi[2], 2.0)
        meta["volume"] = [lo.round(3).tolist(), hi.round(3).tolist()]
    with renderer, CaptureWriter(out, cams, fps, subject=placed.skeleton.name,
                                 labels=placed.labels, video=video, overwrite=overwrite,
                                 metadata=meta) as writer:
        for cam in cams:
            writer.write_background(cam.name, renderer.background(cam.name))
        for k in iterate(range(len(placed)), f"synth {out.name}", enabled=progress):
            fr = renderer.render(body, placed.poses[k], placed.root[k], frame=span.start + k)
            writer.write_frame(k, fr.images)
            writer.write_true_silhouettes(k, fr.silhouettes)
        writer.write_motion(placed)
    return out

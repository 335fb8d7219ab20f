"""Synthesize a studio capture of any canonical Motion (mocap clip or procedural motion).

The motion is placed in the studio, the subject's body (``body.BodyModel``) is posed and
rendered from every camera (``render.StudioRenderer``), and the capture directory is written
atomically (``tools.io.capture.CaptureWriter``) with the background plates, the exact silhouettes
and the placed Motion as mocap ground truth, so that the rest of the pipeline cannot tell it
from a real capture (except by the extra ground truth).
"""

from __future__ import annotations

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
) -> Path:
    """Render a motion in the synthetic studio and write it as a capture directory.

    Parameters
    ----------
    motion : Motion on the canonical skeleton; resampled to ``fps`` when its rate differs
    out_dir : the capture directory (must not exist unless ``overwrite``)
    cameras : the rig; default ``ring_rig(8, size=size)`` (given cameras keep their own sizes)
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

    Returns
    -------
    Path of the capture directory.
    """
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
    cams = ring_rig(8, size=tuple(size)) if cameras is None else list(cameras)
    body = BodyModel(placed.skeleton, body_shape)
    renderer = StudioRenderer(cams, studio, seed=seed)
    meta = {
        "synthetic": {
            "source": motion.name,
            "frames": [span.start, span.stop],
            "placement": placement,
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

"""The view of a shape-context bank (Sec. 5.1: the shape contexts of "one chosen camera").

The paper names no rule for choosing the camera. **Decision**: the camera whose silhouettes
tell the training poses apart best, judged on the training data alone. For every camera that
all training captures have, its shape contexts are described, a codebook is fitted and the
bag-of-features normalized as the bank would (``FeatureNormalizer``); then each training
frame is matched to the training frame nearest to it in that feature, leaving out the frames
within ``window`` of it in its own clip (so that the match is a pose seen again: a later
cycle, another clip, action or subject, not the next frame). The camera's score is the RMS
joint distance between the frames' poses and their matches' (``pose_separation_mm``); the
lowest score wins if it is clearly lower than the first camera's (by ``MARGIN``, 10%: twice
the scores' spread over codebook seeds), else the first camera stays; ties go to the earlier
camera. ``train --camera NAME`` still fixes the
view by hand (the paper's literal choice), and a bank records every camera's score
(``settings["camera_scores"]``).

Why: one view's contour is ambiguous in ways that depend on where the camera stands against
the motion. Measured on the tuning sets' training-only data (8-camera ring; the pose of the
feature-nearest training frame for each frame of the test crossfade, RMS mm): on CMU walk /
jog in a bank of subjects 7, 8 and 9 (tuning Set 12) the first camera gave 151.7 and the
chosen one 87.5; the oblique views 64-88, the axis-aligned ones 108-160 (a view along or
across the walk does not tell the left leg from the right), and their training scores 23-33
against 41-65, whatever the codebook's seed (0-2) and with the scoring codebook's
subsampling. On the Bandai waves (tuning Set 14) the first camera 38.3, the chosen one 38.1.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from hulltrack.descriptors.normalize import FeatureNormalizer

WINDOW = 10
"""Frames either side of a training frame, in its own clip, that may not be its match."""

MARGIN = 0.1
"""How much lower (relative) another camera's score must be to replace the first camera."""

_CHUNK = 1024  # rows of the distance matrix at a time (memory: _CHUNK x N floats)


def pose_separation_mm(features: np.ndarray, positions: np.ndarray, clip_ids: np.ndarray,
                       frame_ids: np.ndarray, window: int = WINDOW) -> float:
    """How well a feature tells the training poses apart (the module docstring's score).

    Parameters
    ----------
    features : (N, F) raw features of the training frames (normalized here as a bank does).
    positions : (N, 17, 3) root-centred, heading-free joint positions of the same frames, on
        one skeleton (metres).
    clip_ids, frame_ids : (N,) each frame's clip and its index in that clip.
    window : frames either side in the same clip left out of a frame's candidates.

    Returns
    -------
    RMS over frames of the per-frame joint RMS (mm) between each frame's pose and the pose of
    its feature-nearest admissible frame; NaN when no frame has an admissible match.
    """
    F = np.asarray(features, dtype=np.float64)
    P = np.asarray(positions, dtype=np.float64)
    clip = np.asarray(clip_ids)
    frame = np.asarray(frame_ids)
    n = len(F)
    if not (len(P) == len(clip) == len(frame) == n):
        raise ValueError(f"pose_separation_mm: {n} features, {len(P)} poses, {len(clip)} clip "
                         f"ids and {len(frame)} frame ids")
    Z = FeatureNormalizer().fit(F).transform(F)
    sq = np.einsum("ij,ij->i", Z, Z)
    match = np.empty(n, dtype=np.intp)
    for lo in range(0, n, _CHUNK):
        hi = min(lo + _CHUNK, n)
        d = sq[lo:hi, None] + sq[None, :] - 2.0 * (Z[lo:hi] @ Z.T)
        near = (clip[lo:hi, None] == clip[None, :]) & (
            np.abs(frame[lo:hi, None] - frame[None, :]) <= window)
        d[near] = np.inf
        j = d.argmin(axis=1)
        match[lo:hi] = np.where(np.isinf(d[np.arange(hi - lo), j]), -1, j)
    ok = match >= 0
    if not ok.any():
        return float("nan")
    err_sq = np.mean(np.sum((P[match[ok]] - P[ok]) ** 2, axis=2), axis=1)
    return float(1000.0 * np.sqrt(err_sq.mean()))


def choose_view(features_by_camera: Mapping[str, np.ndarray], positions: np.ndarray,
                clip_ids: np.ndarray, frame_ids: np.ndarray, window: int = WINDOW,
                margin: float = MARGIN) -> tuple[str, dict[str, float]]:
    """The camera of lowest ``pose_separation_mm`` and every camera's score.

    ``features_by_camera``: each camera's (N, F) raw features of the same N training frames,
    in the order ties are broken by (the earlier wins). A camera whose score is NaN (no
    admissible match) loses to any other. The first camera (the paper-literal default, and
    the one the bank took before) is kept unless the lowest score is below ``1 - margin``
    times its own: the scores move by up to ~5% with the codebook's seed, and on the Bandai
    waves (tuning Set 14) a near tie (26.8 against 27.3 mm) had chosen a view in which M5
    named the wave on 54% of frames away from transitions (seeds 0-2; 100% in the first
    camera's, seed 0) and tracked 41.7 mm against 38.3.
    """
    if not features_by_camera:
        raise ValueError("choose_view: no cameras to choose from")
    scores = {cam: pose_separation_mm(F, positions, clip_ids, frame_ids, window)
              for cam, F in features_by_camera.items()}
    order = list(scores)
    best = min(order, key=lambda c: (np.isnan(scores[c]), scores[c] if not np.isnan(scores[c])
                                     else 0.0, order.index(c)))
    first = order[0]
    if not np.isnan(scores[first]) and not scores[best] < (1.0 - margin) * scores[first]:
        best = first
    return best, scores


def clip_frame_ids(clip_lengths: Sequence[int], first_clip: int = 0
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(clip id, frame index in its clip) of frames laid out clip after clip; clip ids
    counted from ``first_clip`` (to join several actions' clips)."""
    lengths = [int(n) for n in clip_lengths]
    clip = np.repeat(np.arange(first_clip, first_clip + len(lengths)), lengths)
    frame = np.concatenate([np.arange(n) for n in lengths]) if lengths else np.zeros(0, int)
    return clip, frame

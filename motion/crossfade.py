"""Join mocap clips of different actions into one sequence with smooth transitions (T2).

The paper's T2 test sequences hold several actions with transitions between them (Sec. 6). The
real data has few such clips (data README section 3), so the experiment also builds them by
crossfading clips of one test subject, the way ``procedural_sequence`` joins its actions:

- **Heading.** Every clip is rotated about world z so that its mean pelvis heading (circular
  mean) equals the first clip's; the first clip is unchanged.
- **Overlap.** The last ``transition_frames`` frames of clip k are played at the same time as
  the first ``transition_frames`` frames of clip k+1 (so the result has
  ``sum(n_k) - (K - 1) * transition_frames`` frames). In that window every joint's local
  rotation is slerped from clip k's to clip k+1's with the smoothstep weight
  ``w_i = smoothstep((i + 1) / (transition_frames + 1))``, i = 0 .. tf-1 (never exactly 0 or
  1, as in ``procedural_sequence``); the root height is blended with the same weight.
- **Horizontal root.** It is integrated from the per-frame horizontal root steps, blended with
  the same weight in the window, so the path is continuous and each step is a convex
  combination of the two clips' steps (never longer than the longer of them); outside the
  windows every clip keeps its own steps, i.e. its own root up to a constant offset. (The
  studio's treadmill placement removes the horizontal translation anyway.)
- **Labels.** Frame labels are each clip's action; **the transition frames carry the label of
  the action being entered**, as in ``procedural_sequence``, so that
  ``motion.procedural.transition_intervals(labels, transition_frames)`` recovers the windows
  between clips of different actions; ``transition_windows`` gives every window.
  ``dominant_labels`` names each window frame by the clip of the larger weight instead (the
  action whose pose the frame mostly is), for a reference that must hold a model of the
  pose shown, such as the error budget's oracle-selection track.
- **Skeleton.** The result uses the first clip's skeleton: the clips must come from one subject
  (clips of one subject read from different files carry the same bone offsets); the poses are
  canonical 51-D rotations, so bone lengths are exactly the first clip's.

``phase_offset`` picks where to cut into the next clip so that its first frames match the
previous clip's last ones (the same gait phase), which keeps a gait-to-gait crossfade from
blending a left stride with a right one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from hulltrack.motion.procedural import transition_intervals
from hulltrack.motion.rotations import slerp_pairs, smoothstep
from hulltrack.motion.skeleton import (
    N_JOINTS,
    POSE_DIM,
    Motion,
    forward_kinematics,
    heading,
    remove_heading,
)

__all__ = [
    "crossfade",
    "dominant_labels",
    "mean_heading",
    "phase_offset",
    "smoothstep_weights",
    "transition_windows",
]


def smoothstep_weights(transition_frames: int) -> np.ndarray:
    """(tf,) weights of the entered clip over a window: smoothstep((i + 1) / (tf + 1))."""
    return smoothstep((np.arange(int(transition_frames)) + 1.0) / (int(transition_frames) + 1.0))


def mean_heading(poses: np.ndarray) -> float:
    """Circular mean of the pelvis heading of (T, 51) poses, radians about world z."""
    yaw = heading(poses)
    return float(np.arctan2(np.sin(yaw).mean(), np.cos(yaw).mean()))


def transition_windows(lengths: list[int], transition_frames: int = 15) -> list[tuple[int, int]]:
    """[start, stop) frames of every crossfade window of clips of these lengths.

    Unlike ``transition_intervals`` (which reads label changes), this lists the window of every
    join, also between two clips of the same action.
    """
    tf = int(transition_frames)
    ends = np.cumsum([int(n) for n in lengths])[:-1]  # window k ends at n_0 + .. + n_k - k tf
    return [(int(e) - (k + 1) * tf, int(e) - k * tf) for k, e in enumerate(ends)]


def dominant_labels(labels: Sequence[str], transition_frames: int = 15) -> list[str]:
    """Frame labels of a crossfade (``crossfade``'s, whose windows carry the entered action)
    with each window frame named by the clip of the larger weight: the previous action while
    the entered clip's smoothstep weight is below 1/2, the entered one from there on.

    The windows are read from the label changes (``procedural.transition_intervals``), as
    ``crossfade`` makes them; labels of any other origin should not be passed.
    """
    out = list(labels)
    lead = int(np.sum(smoothstep_weights(transition_frames) < 0.5))
    for start, stop in transition_intervals(out, transition_frames):
        end = min(start + lead, stop)
        out[start:end] = [out[start - 1]] * (end - start)
    return out


def _check(motions: list[Motion], tf: int) -> None:
    if not motions:
        raise ValueError("crossfade: no clips")
    if int(tf) != tf or tf < 0:
        raise ValueError(f"crossfade: transition_frames must be an integer >= 0, got {tf}")
    fps = motions[0].fps
    for k, m in enumerate(motions):
        if abs(m.fps - fps) > 1e-9:
            raise ValueError(f"crossfade: clip {k} ({m.name}) is at {m.fps} fps, clip 0 at {fps}")
        # a middle clip blends tf frames in and tf frames out: the windows must not overlap
        need = tf * ((k > 0) + (k < len(motions) - 1))
        if len(m) < max(need, 1):
            raise ValueError(f"crossfade: clip {k} ({m.name}) has {len(m)} frames, needs at "
                             f"least {max(need, 1)} for transition_frames={tf}")


def crossfade(motions: list[Motion], transition_frames: int = 15,
              labels: list[str] | None = None) -> Motion:
    """Join clips with slerp crossfades into one labelled sequence (see the module docstring).

    Parameters
    ----------
    motions : clips of one subject, at one frame rate
    transition_frames : length of each crossfade window (frames); 0 cuts without blending
    labels : one action per clip; default each clip's first frame label, else its name

    Returns
    -------
    Motion on the first clip's skeleton, with per-frame labels (the window frames labelled
    with the action entered); its name joins the clip names with "+".
    """
    tf = int(transition_frames)
    _check(motions, transition_frames)
    if labels is None:
        labels = [m.labels[0] if m.labels else m.name for m in motions]
    if len(labels) != len(motions):
        raise ValueError(f"crossfade: {len(labels)} labels for {len(motions)} clips")
    yaw0 = mean_heading(motions[0].poses)
    aligned = []
    for m in motions:
        a = yaw0 - mean_heading(m.poses)  # rotate the clip by a about world z
        poses = remove_heading(m.poses, yaw=np.full(len(m), -a))
        c, s = np.cos(a), np.sin(a)
        root = m.root.copy()
        root[:, :2] = m.root[:, :2] @ np.array([[c, s], [-s, c]])
        aligned.append((poses, root))

    w = smoothstep_weights(tf)
    quats, heights, steps, frame_labels = [], [], [], []
    prev_tail = None  # (quats, heights, steps) of the previous clip's last tf frames
    for k, (poses, root) in enumerate(aligned):
        n = len(poses)
        q = Rotation.from_rotvec(poses.reshape(-1, 3)).as_quat().reshape(n, N_JOINTS, 4)
        z = root[:, 2]
        # step into frame i (frame 0 of the first clip has none)
        d = np.vstack([np.zeros((1, 2)), np.diff(root[:, :2], axis=0)])
        head = 0
        if prev_tail is not None and tf > 0:
            pq, pz, pd = prev_tail
            r = slerp_pairs(Rotation.from_quat(pq.reshape(-1, 4)),
                             Rotation.from_quat(q[:tf].reshape(-1, 4)), np.repeat(w, N_JOINTS))
            quats.append(r.as_quat().reshape(tf, N_JOINTS, 4))
            heights.append((1.0 - w) * pz + w * z[:tf])
            # the first window frame steps from the previous clip's last pure frame: clip k's
            # own step into its frame 0 is unknown, so that frame keeps the previous clip's
            dk = d[:tf].copy()
            dk[0] = pd[0]
            steps.append((1.0 - w)[:, None] * pd + w[:, None] * dk)
            frame_labels += [labels[k]] * tf
            head = tf
        tail = n - tf if k < len(aligned) - 1 else n
        quats.append(q[head:tail])
        heights.append(z[head:tail])
        dd = d[head:tail].copy()
        if k > 0 and head == 0 and tail > 0:
            dd[0] = 0.0  # a hard cut (tf = 0): the clip starts where the previous one stopped
        steps.append(dd)
        frame_labels += [labels[k]] * (tail - head)
        if k < len(aligned) - 1:
            prev_tail = (q[tail:], z[tail:], d[tail:])
    quat = np.concatenate(quats)
    total = len(quat)
    out_poses = Rotation.from_quat(quat.reshape(-1, 4)).as_rotvec().reshape(total, POSE_DIM)
    out_root = np.empty((total, 3))
    out_root[:, :2] = aligned[0][1][0, :2] + np.cumsum(np.concatenate(steps), axis=0)
    out_root[:, 2] = np.concatenate(heights)
    name = "+".join(m.name for m in motions)
    return Motion(motions[0].skeleton, out_poses, out_root, motions[0].fps, name, frame_labels)


def phase_offset(a: Motion, b: Motion, transition_frames: int = 15, search: int = 40) -> int:
    """Where to start clip b so that its first frames best match clip a's last ones.

    The offset o in [0, min(search, len(b) - tf + 1)) minimizing the mean squared distance
    between the root-relative, heading-free joint positions (on a's skeleton) of a's last
    ``transition_frames`` frames and of b's frames o .. o + tf - 1. For gaits this is the
    offset of the same phase of the cycle.
    """
    tf = max(int(transition_frames), 1)
    if len(a) < tf or len(b) < tf:
        raise ValueError(f"phase_offset: clips of {len(a)} and {len(b)} frames, need >= {tf}")
    n_off = max(1, min(int(search), len(b) - tf + 1))
    tail = forward_kinematics(a.skeleton, remove_heading(a.poses[-tf:]))
    pb = forward_kinematics(a.skeleton, remove_heading(b.poses[:n_off + tf - 1]))
    win = np.lib.stride_tricks.sliding_window_view(pb, tf, axis=0)  # (n_off, 17, 3, tf)
    cost = np.mean((win - np.moveaxis(tail, 0, -1)[None]) ** 2, axis=(1, 2, 3))
    return int(np.argmin(cost))

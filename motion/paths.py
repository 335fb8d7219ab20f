"""Transition paths between two actions (paper Sec. 4.2; NOTES.md "Transition paths", P1-P4).

Pose vectors
------------
A pose is compared through its 3D joint positions: ``y`` = the 17 joints of the heading-free
pose (``remove_heading``) by forward kinematics without root, minus the pelvis, flattened to
51 values (``pose_frame_positions``). Both clips of a pair are put on one skeleton (the first
clip's) so that the distances measure pose, not body size.

End points (4.2.1)
------------------
``find_end_points``: (i, j) pairs that are local maxima of the similarity -||y^a_i - y^b_j||
over the (T_a, T_b) distance matrix (``scipy.ndimage.maximum_filter``, window 2 r + 1 with
the suppression radius r = ``radius``), kept when the distance is below a threshold.
**Decision, the threshold rule** (the paper set it by hand): ``rule="step"`` (default) keeps
pairs whose distance is at most ``factor`` (6) times the typical motion of one frame, the
median frame-to-frame step ||y_{k+1} - y_k|| of the two clips pooled: a pair is an end point
when a path of a handful of frames at the clips' own pace joins it. ``rule="percentile"``
keeps pairs below the ``factor``-th percentile of all pair distances instead; an explicit
``threshold`` (metres, in the 51-D norm) overrides both. **Decision, the suppression radius**:
``radius`` = 8 frames (a quarter of a walking cycle at 30 fps), after which a greedy pass keeps
the most similar pair of any two closer than ``radius`` (ties of plateaus), so that one gait
cycle pair yields one or two end points (the paper: "whenever the left or right leg touched
the ground"). Pairs within 2 frames of a clip's ends are dropped, since a path's junction test
needs two samples beyond each end point (below); the maxima are those among the remaining
pairs. **An action of several clips** (captures, takes, subjects; ``clips_a``, ``clips_b``):
each pair of clips is searched on its own (steps, maxima and margins never cross from one
clip to the next, since the jump between two takes is no motion), and each path is
synthesized within the clips of its end points.

Synthesis (4.2.2)
-----------------
``synthesize_path(a, i, b, j)``: joint rotations (quaternions) slerped per joint (scipy
``Slerp``'s formula, vectorized over the joints) from the heading-free pose a_i to b_j, the root
height linearly with them.

- P1: theta_k is the angle between consecutive pose vectors (cos theta_k = y_k . y_{k-1} /
  (|y_k| |y_{k-1}|), computed as 2 atan2(|u - v|, |u + v|) of the unit vectors for accuracy),
  theta''_k = (theta_k - theta_{k-1}) - (theta_{k-1} - theta_{k-2}). Over the samples
  i - T .. i + T of a and j - T .. j + T of b (clipped to the clips; T = 30), ``theta2_max`` =
  max |theta''| and ``y_max`` = max ||y_{k+1} - y_k||. **Decision**: the magnitude |theta''|
  is compared (curvature either way), and P1 is evaluated once, around the first end points.
- P2: the path is re-parametrised by the arc length of its joint positions (the slerp sampled
  on a dense grid of ``n_dense`` = 65 values of its parameter, chords accumulated, then the
  chords between the chosen points corrected iteratively until they have the requested
  lengths; the steps of the real slerped poses match them to ~1e-5 relative), with two
  spacings of the N_I synthesized poses (N_I + 1 steps, counting the two onto the end poses):

  * ``spacing="equal"``, the paper's literal P2: **all steps of one length h**, N_I the
    smallest count (at least ``min_synth`` = 1) with h <= y_max. A fixed pair of end points is
    in general no whole number of y_max apart, so "steps = y_max" becomes "steps equal, y_max
    rounded down to a whole number of steps": y_max N_I / (N_I + 1) < h <= y_max. theta''^s
    is then ~0 (uniform) inside the path.
  * ``spacing="ramp"`` (**default, decision**): step lengths growing linearly from the source's
    own pace at the junction, ||y^a_i - y^a_{i-1}||, to the target's, ||y^b_{j+1} - y^b_j||
    (each floored at 0.25 y_max so a resting end does not ask for an endless path), scaled to
    end exactly on b_j; N_I + 1 = round(2 L / (pace_a + pace_b)) for the path length L, more
    if a step would exceed y_max. This is the other reading of "theta''^s_k = theta''^s_l for
    all k, l": a *constant* theta'' (a pace changing at a constant rate), which the condition
    only constrains if the steps may vary. Why it is the default: with equal steps at the
    fastest pace y_max, the junction with the slower action (a walk's samples against a jog's
    y_max) always breaks theta''_max, and moving the end points apart does not change that, so
    on smooth (procedural) clips nearly every walk <-> jog and dance <-> dance path is rejected
    (measured: walk <-> jog 0-2 of 16 accepted, wave_both <-> wave_left 0 of 12), while the
    ramp keeps the samples' pace at both junctions and is accepted (16 of 16, 10 of 12).

  **Decision, theta'' at the junctions**: theta'' is evaluated over the path *including*
  its junctions with the samples, on (y^a_{i-2}, y^a_{i-1}, y^a_i, y^s_1 .. y^s_N, y^b_j,
  y^b_{j+1}, y^b_{j+2}) (N_I + 3 values, each involving at least one path step): that is where
  the path can break the smoothness of the samples. If max |theta''^s| > theta2_max the end
  points move apart (i <- i - 1, j <- j + 1) and P2 repeats, up to ``max_shift`` (= T, so the
  junction samples stay inside the P1 windows), the clips' ends, or ``max_frames`` (60)
  synthesized frames; a path that never passes is returned with ``accepted=False``.
- P3: ``transition_paths`` synthesizes both directions, a -> b from (i, j) and b -> a from
  (j, i) (the latter moving j back and i forward).
- P4: one path per pair of end points (the paper's footnote 3). **Decision**: at most
  ``max_pairs`` = 8 end point pairs (the most similar) per pair of actions, so that two long
  periodic clips (one end point per cycle pair) do not swamp a model with path samples; the
  footnote leaves the number of paths to the task.

``PathOptions`` holds all these settings in one typed record (what a bank stores), and
``world_path_joints`` places a path's heading-free rows back in the world of its end frames
(the input of the path features, Sec. 5.2).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.ndimage import maximum_filter
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation

from hulltrack.motion.skeleton import (
    N_JOINTS,
    POSE_DIM,
    Motion,
    Skeleton,
    forward_kinematics,
    heading,
    remove_heading,
)

__all__ = [
    "PathOptions",
    "TransitionPath",
    "clip_spans",
    "find_end_points",
    "pose_angles",
    "pose_frame_positions",
    "synthesize_path",
    "theta2",
    "transition_paths",
    "world_path_joints",
    "world_path_poses",
]

_MARGIN = 2  # samples needed beyond an end point by the junction test
_MIN_PACE = 0.25  # "ramp": slowest junction pace, as a fraction of y_max
RULES = ("step", "percentile")  # threshold rules of find_end_points
SPACINGS = ("ramp", "equal")  # step spacings of synthesize_path


@dataclass(frozen=True)
class PathOptions:
    """The settings of ``transition_paths``: its end points (``find_end_points``) and its
    synthesis (``synthesize_path``); the defaults are the module docstring's decisions.

    A bank stores them (``to_dict``) and reuses them for every later action (``add_action``).

    Attributes
    ----------
    threshold, rule, factor, radius, max_pairs
        ``find_end_points``'s threshold (metres, overrides ``rule``), threshold rule
        ("step" | "percentile"), its factor, suppression radius (frames) and pair cap.
    T, max_frames, max_shift, min_synth, spacing
        ``synthesize_path``'s P1 window half-width, largest N_I, largest number of P2 moves
        (None: T), smallest N_I and step spacing ("ramp" | "equal").
    """

    threshold: float | None = None
    rule: str = "step"
    factor: float | None = None
    radius: int = 8
    max_pairs: int | None = 8
    T: int = 30
    max_frames: int = 60
    max_shift: int | None = None
    min_synth: int = 1
    spacing: str = "ramp"

    def __post_init__(self) -> None:
        # checked here, not first in the middle of training a bank
        if self.rule not in RULES:
            raise ValueError(f"path options: unknown rule {self.rule!r} {RULES}")
        if self.spacing not in SPACINGS:
            raise ValueError(f"path options: unknown spacing {self.spacing!r} {SPACINGS}")

    def end_point_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of ``find_end_points``."""
        return {"threshold": self.threshold, "rule": self.rule, "factor": self.factor,
                "radius": self.radius, "max_pairs": self.max_pairs}

    def synthesis_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of ``synthesize_path`` (but the skeleton and the names)."""
        return {"T": self.T, "max_frames": self.max_frames, "max_shift": self.max_shift,
                "min_synth": self.min_synth, "spacing": self.spacing}

    def to_dict(self) -> dict[str, Any]:
        """Plain values (every field)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PathOptions:
        """From ``to_dict`` (missing fields take their defaults); an unknown key is an error."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"path options: unknown option(s) {unknown}; known: {sorted(names)}")
        return cls(**d)


@dataclass
class TransitionPath:
    """One synthesized transition from frame ``i`` of the source to frame ``j`` of the target.

    Attributes
    ----------
    source, target : str or None
        Action names (source -> target).
    i, j : int
        End frames actually used (after P2 moved them apart), in source and target.
    i0, j0 : int
        The end point pair the search started from.
    poses : (K, 51)
        Heading-free joint rotations (rotation vectors). **Rows 0 and K-1 are the two end poses**
        (source frame i and target frame j, heading removed); rows 1 .. K-2 are the
        ``n_synth`` synthesized poses.
    positions : (K, 17, 3)
        Root-centred joint positions of the rows (on the source clip's skeleton unless another
        was given).
    root_height : (K,)
        Root (pelvis) height, interpolated linearly with the slerp parameter.
    u : (K,)
        Slerp parameter of each row (0 and 1 at the ends).
    n_synth : int
        N_I, the number of synthesized poses (K - 2).
    step : float
        Mean length of the path's K - 1 steps ||y_{k+1} - y_k|| (51-D, metres); with
        ``spacing="equal"`` every step has this length.
    y_max, theta2_max : float
        P1's largest sample step and largest |theta''| near the end points.
    theta2_path : (N_I + 3,)
        theta'' along the path including its junctions (module docstring).
    accepted : bool
        max |theta2_path| <= theta2_max.
    shifts : int
        How many times P2 moved the end points apart.
    """

    source: str | None
    target: str | None
    i: int
    j: int
    i0: int
    j0: int
    poses: np.ndarray
    positions: np.ndarray
    root_height: np.ndarray
    u: np.ndarray
    n_synth: int
    step: float
    y_max: float
    theta2_max: float
    theta2_path: np.ndarray
    accepted: bool
    shifts: int

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def steps(self) -> np.ndarray:
        """(K-1,) lengths of the path's steps between consecutive rows."""
        y = self.positions.reshape(len(self.positions), -1)
        return np.linalg.norm(np.diff(y, axis=0), axis=1)


# ---------------------------------------------------------------------------- pose vectors
def pose_frame_positions(motion: Motion, skeleton: Skeleton | None = None) -> np.ndarray:
    """(T, 17, 3) root-centred, heading-aligned joint positions of a clip.

    Parameters
    ----------
    motion : Motion
    skeleton : Skeleton, optional
        Skeleton to pose (default the motion's own): comparing two subjects' clips on one
        skeleton makes the distance a distance of poses.
    """
    skel = motion.skeleton if skeleton is None else skeleton
    pos = forward_kinematics(skel, remove_heading(motion.poses))
    return pos - pos[:, :1]


def _flat(pos: np.ndarray) -> np.ndarray:
    pos = np.asarray(pos, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[1:] != (N_JOINTS, 3):
        raise ValueError(f"joint positions must be (T, 17, 3), got {pos.shape}")
    return pos.reshape(len(pos), -1)


def pose_angles(y: np.ndarray) -> np.ndarray:
    """P1: theta_k, angle between consecutive pose vectors y_k and y_{k-1}; (T-1,) for (T, D).

    Entry k-1 holds theta_k. Uses 2 atan2(|u - v|, |u + v|) of the unit vectors, which equals
    arccos(u . v) without its loss of precision at small angles.
    """
    y = np.asarray(y, dtype=np.float64).reshape(len(y), -1)
    norm = np.linalg.norm(y, axis=1, keepdims=True)
    if np.any(norm == 0):
        raise ValueError("pose vector of zero length (all joints at the root)")
    u = y / norm
    return 2.0 * np.arctan2(np.linalg.norm(u[1:] - u[:-1], axis=1),
                            np.linalg.norm(u[1:] + u[:-1], axis=1))


def theta2(y: np.ndarray) -> np.ndarray:
    """P1: theta''_k = (theta_k - theta_{k-1}) - (theta_{k-1} - theta_{k-2}); (T-3,) for (T, D).

    Entry m holds theta''_{m+3} (it involves y_m .. y_{m+3}).
    """
    th = pose_angles(y)
    return th[2:] - 2.0 * th[1:-1] + th[:-2]


# ------------------------------------------------------------------------------ end points
def find_end_points(
    pos_a: np.ndarray,
    pos_b: np.ndarray,
    threshold: float | None = None,
    rule: str = "step",
    factor: float | None = None,
    radius: int = 8,
    max_pairs: int | None = 8,
    clips_a: Sequence[int] | None = None,
    clips_b: Sequence[int] | None = None,
) -> list[tuple[int, int]]:
    """End points of transition paths between two clips (Sec. 4.2.1).

    Parameters
    ----------
    pos_a, pos_b : (T_a, 17, 3), (T_b, 17, 3)
        Root-centred, heading-aligned joint positions (``pose_frame_positions``).
    threshold : float, optional
        Largest distance ||y^a_i - y^b_j|| of an end point (metres, 51-D norm); overrides
        ``rule``.
    rule : {"step", "percentile"}
        "step": threshold = ``factor`` (default 6) x the median frame-to-frame step of the two
        clips pooled. "percentile": threshold = the ``factor``-th (default 5) percentile of all
        pair distances.
    factor : float, optional
    radius : int
        Non-maximum suppression radius in frames (window 2 radius + 1 in both clips).
    max_pairs : int or None
        Keep at most this many pairs, the most similar (None: all).
    clips_a, clips_b : sequence of int, optional
        The lengths of the clips that ``pos_a`` / ``pos_b`` join (an action trained from
        several captures or takes; None: one clip). A clip's frames are compared with the
        other action's as they are, but no step, maximum or margin crosses from one clip to
        the next: the jump between two takes is no motion of the subject's.

    Returns
    -------
    list of (i, j), sorted by distance (most similar first); every pair is a local maximum of
    the similarity among the pairs of its two clips, below the threshold, and at least 2 frames
    from both of its clips' ends.
    """
    ya, yb = _flat(pos_a), _flat(pos_b)
    if radius < 1 or int(radius) != radius:
        raise ValueError(f"find_end_points: radius must be a positive integer, got {radius}")
    radius = int(radius)
    if min(len(ya), len(yb)) < 2 * _MARGIN + 1:
        raise ValueError(f"find_end_points: clips of {len(ya)} and {len(yb)} frames are too short "
                         f"(need {2 * _MARGIN + 1})")
    spans_a, spans_b = clip_spans(len(ya), clips_a), clip_spans(len(yb), clips_b)
    dist = cdist(ya, yb)
    if threshold is None:
        if rule == "step":
            f = 6.0 if factor is None else float(factor)
            steps = np.concatenate([_clip_steps(ya, spans_a), _clip_steps(yb, spans_b)])
            threshold = f * float(np.median(steps))
        elif rule == "percentile":
            f = 5.0 if factor is None else float(factor)
            if not 0 < f <= 100:
                raise ValueError(f"find_end_points: percentile must be in (0, 100], got {f}")
            threshold = float(np.percentile(dist, f))
        else:
            raise ValueError(f"find_end_points: unknown rule {rule!r} {RULES}")
    # the maxima are taken over each clip pair's admissible pairs only: mocap clips often begin
    # or end in a shared rest pose, whose pairs at the clips' ends would otherwise suppress
    # every pair within the radius of them and leave two such actions without any end point
    peak = np.zeros(dist.shape, dtype=bool)
    for a0, a1 in spans_a:
        for b0, b1 in spans_b:
            if min(a1 - a0, b1 - b0) < 2 * _MARGIN + 1:
                continue  # a clip too short to hold an end point
            sim = -dist[a0:a1, b0:b1]
            sim[:_MARGIN] = sim[-_MARGIN:] = -np.inf
            sim[:, :_MARGIN] = sim[:, -_MARGIN:] = -np.inf
            peak[a0:a1, b0:b1] = (sim >= maximum_filter(sim, size=2 * radius + 1, mode="nearest")
                                  ) & np.isfinite(sim)
    peak &= dist <= threshold
    cand = np.argwhere(peak)
    cand = cand[np.argsort(dist[cand[:, 0], cand[:, 1]], kind="stable")]
    # the clip pair of each candidate: suppression acts within one clip pair only
    pair = _clip_of(spans_a, cand[:, 0]) * len(spans_b) + _clip_of(spans_b, cand[:, 1])
    kept: list[tuple[int, int, int]] = []
    for (i, j), k in zip(cand, pair):  # greedy suppression of plateau ties (a handful)
        if all(k != kk or max(abs(i - p), abs(j - q)) > radius for p, q, kk in kept):
            kept.append((int(i), int(j), int(k)))
            if max_pairs is not None and len(kept) >= max_pairs:
                break
    return [(i, j) for i, j, _ in kept]


def clip_spans(n: int, clips: Sequence[int] | None) -> list[tuple[int, int]]:
    """The [start, stop) frames of each clip of a motion of n frames that joins clips of the
    given lengths (None: one clip)."""
    if clips is None:
        return [(0, n)]
    lengths = [int(c) for c in clips]
    if sum(lengths) != n or min(lengths, default=0) < 1:
        raise ValueError(f"clip lengths {lengths} do not split a motion of {n} frames")
    stops = np.cumsum(lengths)
    return [(int(b - c), int(b)) for b, c in zip(stops, lengths)]


def _clip_of(spans: list[tuple[int, int]], frames: np.ndarray) -> np.ndarray:
    """The index of the clip (of ``clip_spans``) that holds each frame."""
    return np.searchsorted([b for _, b in spans], np.asarray(frames), side="right")


def _clip_steps(y: np.ndarray, spans: list[tuple[int, int]]) -> np.ndarray:
    """The frame-to-frame steps ||y_{k+1} - y_k|| within each clip (none across two clips)."""
    return np.concatenate([np.linalg.norm(np.diff(y[a:b], axis=0), axis=1) for a, b in spans])


# ------------------------------------------------------------------------------- synthesis
def _window(n: int, centre: int, T: int) -> tuple[int, int]:
    return max(0, centre - T), min(n - 1, centre + T)


def _p1(y: np.ndarray, centre: int, T: int) -> tuple[float, float]:
    """Largest step and largest |theta''| among the samples centre - T .. centre + T."""
    lo, hi = _window(len(y), centre, T)
    seg = y[lo:hi + 1]
    step = float(np.linalg.norm(np.diff(seg, axis=0), axis=1).max())
    th2 = np.abs(theta2(seg)) if len(seg) >= 4 else np.zeros(1)
    return step, float(th2.max())


class _SlerpPath:
    """Per-joint slerp between two heading-free poses, with joint positions along it.

    The geodesic interpolation ``r_a * exp(u log(r_a^-1 r_b))`` of every joint at once, the
    formula of ``scipy.spatial.transform.Slerp`` (tests check it against one Slerp per
    joint) vectorized over the 17 joints, which is 20x faster than 17 Slerp objects.
    """

    def __init__(self, pose_a: np.ndarray, pose_b: np.ndarray, skeleton: Skeleton):
        self.ra = Rotation.from_rotvec(np.asarray(pose_a, dtype=np.float64).reshape(N_JOINTS, 3))
        rb = Rotation.from_rotvec(np.asarray(pose_b, dtype=np.float64).reshape(N_JOINTS, 3))
        self.rel = (self.ra.inv() * rb).as_rotvec()  # shortest arc per joint
        self.skeleton = skeleton

    def poses(self, u: np.ndarray) -> np.ndarray:
        u = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
        ra = Rotation.from_rotvec(np.tile(self.ra.as_rotvec(), (len(u), 1)))
        step = Rotation.from_rotvec((u[:, None, None] * self.rel[None]).reshape(-1, 3))
        return (ra * step).as_rotvec().reshape(len(u), POSE_DIM)

    def y(self, u: np.ndarray) -> np.ndarray:
        pos = forward_kinematics(self.skeleton, self.poses(u))
        return (pos - pos[:, :1]).reshape(len(pos), -1)


def _place(yd: np.ndarray, ud: np.ndarray, weights: np.ndarray, iters: int = 50,
           tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Points on a densely sampled curve whose chords are proportional to ``weights``.

    The curve is the piecewise-linear interpolation of ``yd`` (M, D) sampled at parameters
    ``ud``; it is re-parametrised by arc length, the arc spacing starts proportional to the
    weights and is corrected by the ratio of each chord to its target until all chords have
    the requested proportions (chords are shorter than arcs where the curve bends).

    Returns
    -------
    u : (n + 1,) parameters of the points, 0 and 1 included, for n = len(weights)
    chords : (n,) their chord lengths
    """
    w = np.asarray(weights, dtype=np.float64)
    seg = np.linalg.norm(np.diff(yd, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    length = s[-1]
    if length <= 1e-12:  # identical end poses
        return np.linspace(0.0, 1.0, len(w) + 1), np.zeros(len(w))
    delta = w / w.sum() * length

    def at(sig: np.ndarray) -> np.ndarray:
        k = np.clip(np.searchsorted(s, sig, side="right") - 1, 0, len(seg) - 1)
        t = np.where(seg[k] > 0, (sig - s[k]) / np.where(seg[k] > 0, seg[k], 1.0), 0.0)
        return yd[k] + t[:, None] * (yd[k + 1] - yd[k])

    for _ in range(iters):
        sig = np.concatenate([[0.0], np.cumsum(delta)])
        sig[-1] = length
        chords = np.linalg.norm(np.diff(at(sig), axis=0), axis=1)
        ratio = chords / (w * chords.sum() / w.sum())
        if np.abs(ratio - 1.0).max() < tol:
            break
        delta = delta / ratio
        delta *= length / delta.sum()
    return np.interp(sig, s, ud), chords


def _step_weights(n: int, spacing: str, s_start: float, s_end: float) -> np.ndarray:
    if spacing == "equal":
        return np.ones(n)
    # "ramp": steps growing linearly from the source's local step to the target's
    m = (np.arange(n) + 0.5) / n
    return s_start + (s_end - s_start) * m


def synthesize_path(
    motion_a: Motion,
    i: int,
    motion_b: Motion,
    j: int,
    T: int = 30,
    max_frames: int = 60,
    max_shift: int | None = None,
    min_synth: int = 1,
    spacing: str = "ramp",
    skeleton: Skeleton | None = None,
    n_dense: int = 65,
    source: str | None = None,
    target: str | None = None,
) -> TransitionPath:
    """Synthesize the transition path from frame i of ``motion_a`` to frame j of ``motion_b``
    (P1, P2; module docstring for the decisions).

    Parameters
    ----------
    motion_a, motion_b : Motion
        Source and target clips.
    i, j : int
        End point pair (``find_end_points``); needs i >= 2 and j <= len(motion_b) - 3.
    T : int
        P1 window half-width (30 in the paper).
    max_frames : int
        Largest number of synthesized poses N_I; a path needing more is rejected.
    max_shift : int, optional
        Largest number of P2 moves of the end points (default T).
    min_synth : int
        Smallest N_I (1: a path always holds at least one new pose).
    spacing : {"ramp", "equal"}
        "ramp" (default): step lengths growing linearly from the source's own step at i
        (||y^a_i - y^a_{i-1}||) to the target's at j (||y^b_{j+1} - y^b_j||), so theta'' is a
        constant along the path and the junctions keep the samples' pace; N_I from the mean
        of the two, at least enough for every step to stay <= y_max. "equal" (the paper's
        literal P2): all steps of one length h, the smallest N_I with h <= y_max.
    skeleton : Skeleton, optional
        Skeleton on which poses become joint positions (default ``motion_a``'s).
    n_dense : int
        Dense samples of the slerp parameter for the arc-length parametrisation.
    source, target : str, optional
        Action names recorded in the result.

    Returns
    -------
    TransitionPath (``accepted`` False when no end points within the limits passed P2).
    """
    ta, tb = len(motion_a), len(motion_b)
    if not (_MARGIN <= i < ta and 0 <= j < tb - _MARGIN):
        raise ValueError(f"synthesize_path: end points (i={i}, j={j}) need {_MARGIN} <= i < "
                         f"{ta} and 0 <= j < {tb - _MARGIN} (two samples beyond each end)")
    if T < 1 or max_frames < min_synth or min_synth < 0:
        raise ValueError(f"synthesize_path: need T >= 1 and max_frames >= min_synth >= 0, got "
                         f"T={T}, max_frames={max_frames}, min_synth={min_synth}")
    if spacing not in SPACINGS:
        raise ValueError(f"synthesize_path: unknown spacing {spacing!r} {SPACINGS}")
    skel = motion_a.skeleton if skeleton is None else skeleton
    max_shift = T if max_shift is None else int(max_shift)
    pa_free, pb_free = remove_heading(motion_a.poses), remove_heading(motion_b.poses)
    ya = _flat(pose_frame_positions(motion_a, skel))
    yb = _flat(pose_frame_positions(motion_b, skel))
    step_a, th2_a = _p1(ya, i, T)
    step_b, th2_b = _p1(yb, j, T)
    y_max, th2_max = max(step_a, step_b), max(th2_a, th2_b)
    if y_max <= 0:
        raise ValueError("synthesize_path: the clips do not move near the end points (y_max = 0)")
    ud = np.linspace(0.0, 1.0, n_dense)

    ii, jj, shift = int(i), int(j), 0
    while True:
        path = _SlerpPath(pa_free[ii], pb_free[jj], skel)
        yd = path.y(ud)
        yd[0], yd[-1] = ya[ii], yb[jj]
        arc = float(np.linalg.norm(np.diff(yd, axis=0), axis=1).sum())
        # local paces at the two junctions, floored so that a resting end (a standing frame)
        # does not ask for an endless path
        s_in = max(float(np.linalg.norm(ya[ii] - ya[ii - 1])), _MIN_PACE * y_max)
        s_out = max(float(np.linalg.norm(yb[jj + 1] - yb[jj])), _MIN_PACE * y_max)
        if spacing == "equal":
            n = max(min_synth + 1, int(np.ceil(arc / y_max - 1e-9)))
        else:
            n = max(min_synth + 1, int(np.rint(2.0 * arc / max(s_in + s_out, 1e-12))))
        u, chords = _place(yd, ud, _step_weights(n, spacing, s_in, s_out))
        while chords.max() > y_max and n <= max_frames:  # keep every step <= y_max
            n += 1
            u, chords = _place(yd, ud, _step_weights(n, spacing, s_in, s_out))
        while spacing == "equal" and n - 1 >= min_synth + 1:
            # chords are shorter than arcs: maybe one step fewer still stays <= y_max
            u2, c2 = _place(yd, ud, np.ones(n - 1))
            if c2.max() > y_max:
                break
            n, u, chords = n - 1, u2, c2
        poses = path.poses(u)
        poses[0], poses[-1] = pa_free[ii], pb_free[jj]
        pos = forward_kinematics(skel, poses)
        pos -= pos[:, :1]
        ys = pos.reshape(len(pos), -1)
        junction = np.concatenate([ya[ii - 2:ii], ys, yb[jj + 1:jj + 3]])
        th2_path = theta2(junction)
        n_synth = n - 1
        fits = n_synth <= max_frames
        accepted = bool(fits and np.abs(th2_path).max() <= th2_max * (1 + 1e-9))
        nxt_i, nxt_j = ii - 1, jj + 1
        done = (accepted or not fits or shift + 1 > max_shift or nxt_i < _MARGIN
                or nxt_j > tb - 1 - _MARGIN)
        if done:
            za, zb = motion_a.root[ii, 2], motion_b.root[jj, 2]
            return TransitionPath(
                source=source, target=target, i=ii, j=jj, i0=int(i), j0=int(j), poses=poses,
                positions=pos, root_height=(1 - u) * za + u * zb, u=u, n_synth=n_synth,
                step=float(np.linalg.norm(np.diff(ys, axis=0), axis=1).mean()), y_max=y_max,
                theta2_max=th2_max, theta2_path=th2_path, accepted=accepted, shifts=shift,
            )
        ii, jj, shift = nxt_i, nxt_j, shift + 1


def _action_name(motion: Motion) -> str:
    if motion.labels:
        return motion.labels[0]
    return motion.name


def transition_paths(
    motion_a: Motion,
    motion_b: Motion,
    options: PathOptions | None = None,
    include_rejected: bool = False,
    clips_a: Sequence[int] | None = None,
    clips_b: Sequence[int] | None = None,
) -> list[TransitionPath]:
    """All transition paths between two actions, both directions (P3), one per end point pair
    (P4).

    Poses of both clips are compared and synthesized on ``motion_a``'s skeleton.

    Parameters
    ----------
    motion_a, motion_b : Motion
    options : PathOptions, optional
        The end-point settings (``find_end_points``) and the synthesis settings
        (``synthesize_path``); the defaults when None.
    include_rejected : bool
        Also return the paths that failed P2.
    clips_a, clips_b : sequence of int, optional
        The lengths of the clips each motion joins (None: one clip). Each path is synthesized
        within the clips of its end points: P1's windows, the junction test and P2's moves of
        the end points stay inside them, and its ``i``, ``j`` (``i0``, ``j0``) are frames of the
        whole motions.

    Returns
    -------
    list of TransitionPath: for each end point pair (i, j), most similar first, the path
    a -> b from (i, j) then the path b -> a from (j, i); paths that failed P2 are left out
    unless ``include_rejected``.
    """
    opts = PathOptions() if options is None else options
    skel = motion_a.skeleton
    pa, pb = pose_frame_positions(motion_a, skel), pose_frame_positions(motion_b, skel)
    pairs = find_end_points(pa, pb, **opts.end_point_kwargs(), clips_a=clips_a, clips_b=clips_b)
    name_a, name_b = _action_name(motion_a), _action_name(motion_b)
    synth = opts.synthesis_kwargs() | {"skeleton": skel}
    spans_a, spans_b = clip_spans(len(motion_a), clips_a), clip_spans(len(motion_b), clips_b)
    out = []
    for i, j in pairs:
        (a0, a1), (b0, b1) = spans_a[int(_clip_of(spans_a, i))], spans_b[int(_clip_of(spans_b, j))]
        ca, cb = motion_a.slice(a0, a1), motion_b.slice(b0, b1)
        for p, (s0, t0) in (
                (synthesize_path(ca, i - a0, cb, j - b0, source=name_a, target=name_b, **synth),
                 (a0, b0)),
                (synthesize_path(cb, j - b0, ca, i - a0, source=name_b, target=name_a, **synth),
                 (b0, a0))):
            if p.accepted or include_rejected:
                out.append(dataclasses.replace(p, i=p.i + s0, j=p.j + t0, i0=p.i0 + s0,
                                               j0=p.j0 + t0))
    return out


# --------------------------------------------------------------------------- world joints
def world_path_poses(motion_a: Motion, i: int, motion_b: Motion, j: int,
                     path_poses: np.ndarray, u: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(K, 51) world-heading poses and (K, 3) roots of a transition path's rows.

    The path's poses are heading-free; its heading is interpolated (unwrapped) between the
    two end frames' headings and its root linearly between their roots, both by the path's
    slerp parameter ``u`` (uniform when omitted), so that its first and last rows coincide
    with the end frames in the world where their hulls were carved.
    """
    s = np.linspace(0.0, 1.0, len(path_poses)) if u is None else np.asarray(u, dtype=np.float64)
    ya, yb = heading(motion_a.poses[i]), heading(motion_b.poses[j])
    yb = ya + np.angle(np.exp(1j * (yb - ya)))
    yaw = (1 - s) * ya + s * yb
    root = (1 - s)[:, None] * motion_a.root[i] + s[:, None] * motion_b.root[j]
    return remove_heading(path_poses, yaw=-yaw), root


def world_path_joints(motion_a: Motion, i: int, motion_b: Motion, j: int,
                      path_poses: np.ndarray, u: np.ndarray | None = None) -> np.ndarray:
    """(K, 17, 3) world joint positions of a transition path's rows (Sec. 5.2 input), at the
    poses and roots of ``world_path_poses``."""
    posed, root = world_path_poses(motion_a, i, motion_b, j, path_poses, u)
    return forward_kinematics(motion_a.skeleton, posed, root)

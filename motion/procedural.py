"""Built-in procedural motions: gaits and arm-waving dances on the canonical skeleton.

These make the synthetic studio (and ``make demo``) independent of any data file. The six gaits
are the paper's Set 3 (walk, slow walk, fast walk, stride, jog, stop-and-start) and the four
arm-waving dances stand in for its Set 1 (Sec. 6).

Model
-----
Everything is a function of one gait phase ``phi`` (cycles; 0 = left heel strike; the right leg
runs half a cycle behind) and of time:

- legs: hip flexion ``off + A cos(2 pi phi)``; knee flexion as two periodic (von Mises) bumps, a
  small one in stance and a large one in swing; ankle dorsi/plantar flexion; slight abduction.
- arms swing counter to the legs (left arm back when the left leg is forward), elbows bent
  (nearly 90 degrees when jogging).
- pelvis yaw / roll (obliquity) and lateral sway towards the stance leg; the thorax
  counter-rotates; the torso leans forward by ``1 + 2.7 v`` degrees at speed ``v`` (m/s).
- root: x advances at the action's speed, y sways, z follows from the leg geometry so that the
  lowest ankle sits at the body's ankle height (``BodyParams.ankle_height``) in every frame;
  the jog adds a flight lift between the stance phases, where both feet leave the floor.
- seeded variation: a smooth random amplitude factor (sd 5 %) and cadence factor (sd 3 %),
  local cubics (PCHIP) through knots every 0.75 s, so that no two cycles are identical; the
  first frames of a longer clip equal a shorter clip of the same seed.

A dance stands in place (speed 0), bobs lightly at the knees and moves the arms through one
cycle per phase cycle (0.5 Hz).

Joint angles are built as intrinsic ``ZXY`` Euler angles per joint (twist about z, then x, then
y), expressed in the parent's frame, whose rest orientation is the world's (x forward, y left,
z up): a rotation of ``-f`` about y swings a hanging bone (thigh, upper arm) forward by ``f``,
``+k`` about y bends the knee, ``+a`` about x lifts a left limb sideways (``-a`` a right one).

Sequences
---------
``procedural_sequence`` joins actions. Segment s covers frames [start_s, start_s + n_s); its
first ``transition_frames`` frames (s >= 1) are the transition from action s-1: both actions are
generated at the same, shared phase (the cadence itself is blended, so the phase is continuous
and the gait cycle never jumps), and every joint rotation is slerped from the old action's to
the new one's with a smoothstep weight; speed, sway and flight lift are blended linearly, the
root is integrated from the blended speed, so it is continuous. **Transition frames are labelled
with the action being entered**; ``transition_intervals(labels, transition_frames)`` recovers
the [start, stop) frame intervals of the transitions from the labels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.spatial.transform import Rotation

from hulltrack.motion.rotations import slerp_pairs, smoothstep
from hulltrack.motion.skeleton import (
    JOINT_INDEX,
    N_JOINTS,
    POSE_DIM,
    Motion,
    Skeleton,
    forward_kinematics,
)

__all__ = [
    "ACTIONS",
    "DANCES",
    "GAITS",
    "SUBJECTS",
    "BodyParams",
    "action_cadence",
    "action_speed",
    "body_skeleton",
    "procedural_motion",
    "procedural_sequence",
    "transition_intervals",
]


# --------------------------------------------------------------------------------------- body
@dataclass(frozen=True)
class BodyParams:
    """Body proportions of a procedural subject.

    Lengths are fractions of the standing height (anthropometric ratios after Drillis & Contini)
    except ``height`` and the two widths, which are in metres.

    Attributes
    ----------
    height : float
        Standing height (floor to top of the head), metres.
    leg_ratio : float
        Hip-joint height above the floor / height (0.53).
    thigh_fraction : float
        Thigh share of the hip-to-ankle length (0.50).
    ankle_ratio : float
        Ankle-joint height above the floor / height (0.039): the floor clearance of the lowest
        joint, so ``ankle_height = ankle_ratio * height``.
    pelvis_ratio : float
        Pelvis joint above the hip joints / height (0.02).
    torso_ratio : float
        Pelvis-to-neck length / height (0.29), split 35 / 40 / 25 % into the pelvis-spine,
        spine-thorax and thorax-neck bones.
    head_ratio : float
        Neck-to-head-joint length / height (0.09).
    arm_ratio : float
        Shoulder-to-wrist length / height (0.33).
    upper_arm_fraction : float
        Upper-arm share of the arm (0.56).
    shoulder_width : float
        Distance between the two shoulder joints, metres (0.36).
    hip_width : float
        Distance between the two hip joints, metres (0.20).
    name : str
        Subject name, given to the skeleton.
    """

    height: float = 1.75
    leg_ratio: float = 0.53
    thigh_fraction: float = 0.50
    ankle_ratio: float = 0.039
    pelvis_ratio: float = 0.02
    torso_ratio: float = 0.29
    head_ratio: float = 0.09
    arm_ratio: float = 0.33
    upper_arm_fraction: float = 0.56
    shoulder_width: float = 0.36
    hip_width: float = 0.20
    name: str = "procedural"

    def __post_init__(self) -> None:
        for f in ("height", "leg_ratio", "thigh_fraction", "ankle_ratio", "pelvis_ratio",
                  "torso_ratio", "head_ratio", "arm_ratio", "upper_arm_fraction",
                  "shoulder_width", "hip_width"):
            v = getattr(self, f)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"BodyParams {self.name!r}: {f} must be positive, got {v}")
        for f in ("thigh_fraction", "upper_arm_fraction"):
            if getattr(self, f) >= 1:
                raise ValueError(f"BodyParams {self.name!r}: {f} must be < 1")
        if self.ankle_ratio >= self.leg_ratio:
            raise ValueError(f"BodyParams {self.name!r}: ankle_ratio must be below leg_ratio")

    @property
    def ankle_height(self) -> float:
        """Height of the ankle joints above the floor when standing (metres)."""
        return self.ankle_ratio * self.height


# One training subject and four test subjects of other proportions (the paper's experiments
# have one training and four test subjects, Sec. 6).
SUBJECTS: dict[str, BodyParams] = {
    "train": BodyParams(name="train"),
    "test1": BodyParams(height=1.86, leg_ratio=0.55, shoulder_width=0.39, name="test1"),
    "test2": BodyParams(height=1.62, leg_ratio=0.51, shoulder_width=0.33, hip_width=0.19,
                        name="test2"),
    "test3": BodyParams(height=1.78, torso_ratio=0.30, arm_ratio=0.345, shoulder_width=0.41,
                        hip_width=0.23, name="test3"),
    "test4": BodyParams(height=1.69, leg_ratio=0.52, thigh_fraction=0.52, arm_ratio=0.32,
                        name="test4"),
}


def body_skeleton(params: BodyParams = BodyParams()) -> Skeleton:
    """The canonical 17-joint skeleton of a procedural body (rest pose upright, arms hanging).

    Parameters
    ----------
    params : BodyParams

    Returns
    -------
    Skeleton named ``params.name``; its rest pose stands on the floor (ankles at
    ``params.ankle_height``) when the pelvis is at ``(leg_ratio + pelvis_ratio) * height``.
    """
    h = params.height
    leg = (params.leg_ratio - params.ankle_ratio) * h
    thigh, shin = params.thigh_fraction * leg, (1.0 - params.thigh_fraction) * leg
    torso = params.torso_ratio * h
    spine, thorax, neck = 0.35 * torso, 0.40 * torso, 0.25 * torso
    arm = params.arm_ratio * h
    upper, fore = params.upper_arm_fraction * arm, (1.0 - params.upper_arm_fraction) * arm
    hw, sw = params.hip_width / 2.0, params.shoulder_width / 2.0
    drop = params.pelvis_ratio * h
    off = np.zeros((N_JOINTS, 3))
    J = JOINT_INDEX
    off[J["lhip"]] = (0.0, hw, -drop)
    off[J["rhip"]] = (0.0, -hw, -drop)
    off[J["lknee"]] = off[J["rknee"]] = (0.0, 0.0, -thigh)
    off[J["lankle"]] = off[J["rankle"]] = (0.0, 0.0, -shin)
    off[J["spine"]] = (0.0, 0.0, spine)
    off[J["thorax"]] = (0.0, 0.0, thorax)
    off[J["neck"]] = (0.0, 0.0, neck)
    off[J["head"]] = (0.0, 0.0, params.head_ratio * h)
    # shoulder joints 60 % of the way from the thorax joint to the neck base
    off[J["lshoulder"]] = (0.0, sw, 0.6 * neck)
    off[J["rshoulder"]] = (0.0, -sw, 0.6 * neck)
    off[J["lelbow"]] = off[J["relbow"]] = (0.0, 0.0, -upper)
    off[J["lwrist"]] = off[J["rwrist"]] = (0.0, 0.0, -fore)
    return Skeleton(off, params.name)


# ------------------------------------------------------------------------------------ actions
@dataclass(frozen=True)
class _Gait:
    """Parameters of a gait (angles in degrees, speed m/s, cadence strides/s)."""

    speed: float
    cadence: float
    hip_amp: float
    hip_off: float
    knee_stance: float
    knee_swing: float
    hip_peak: float = 0.96     # phase of the maximal hip flexion (just before heel strike)
    swing_peak: float = 0.72   # phase of the swing knee-flexion peak
    stance_peak: float = 0.15  # phase of the stance knee-flexion peak
    stance_kappa: float = 8.0  # width of the stance bump (von Mises concentration)
    swing_kappa: float = 2.2   # width of the swing bump
    stance: float = 0.62       # stance fraction of the cycle (duty factor)
    arm_amp: float = 16.0
    arm_off: float = 0.0
    elbow: float = 18.0
    elbow_amp: float = 8.0
    yaw: float = 5.0
    roll: float = 4.0
    sway: float = 0.025        # lateral pelvis sway, metres
    flight: float = 0.0        # flight lift, metres (both feet off the floor)
    heel_rise: float = 0.08    # ankle rise at push-off (heel off, toes on the floor), metres
    stop_start: bool = False
    kind: str = "gait"


@dataclass(frozen=True)
class _Dance:
    """An arm-waving dance (angles in degrees); ``arms`` selects the arm pattern."""

    arms: str
    cadence: float = 0.5
    speed: float = 0.0
    kind: str = "dance"


_SPECS: dict[str, _Gait | _Dance] = {
    "walk": _Gait(speed=1.30, cadence=0.93, hip_amp=20, hip_off=5, knee_stance=15, knee_swing=60),
    "slow_walk": _Gait(speed=0.90, cadence=0.78, hip_amp=16, hip_off=4, knee_stance=10,
                       knee_swing=55, stance=0.65, arm_amp=10, elbow=15, elbow_amp=5, yaw=3,
                       roll=3, sway=0.03, heel_rise=0.06),
    "fast_walk": _Gait(speed=1.90, cadence=1.08, hip_amp=24, hip_off=6, knee_stance=20,
                       knee_swing=65, stance=0.58, arm_amp=24, elbow=30, elbow_amp=10, yaw=7,
                       roll=5, sway=0.02, heel_rise=0.10),
    # long steps at a low cadence: stride length 2.0 m
    "stride": _Gait(speed=1.60, cadence=0.80, hip_amp=27, hip_off=5, knee_stance=15,
                    knee_swing=65, stance=0.60, arm_amp=22, elbow=20, yaw=10, sway=0.02,
                    heel_rise=0.11),
    "jog": _Gait(speed=3.00, cadence=1.40, hip_amp=26, hip_off=6, knee_stance=37,
                 knee_swing=105, hip_peak=0.92, swing_peak=0.66, stance_peak=0.15,
                 stance_kappa=3.0, swing_kappa=3.0, stance=0.38, heel_rise=0.06,
                 arm_amp=30, arm_off=10, elbow=85, elbow_amp=12, yaw=8, roll=5, sway=0.015,
                 flight=0.04),
    "stop_and_start": _Gait(speed=1.30, cadence=0.93, hip_amp=20, hip_off=5, knee_stance=15,
                            knee_swing=60, stop_start=True),
    "wave_both": _Dance("wave_both"),
    "wave_left": _Dance("wave_left"),
    "wave_right": _Dance("wave_right"),
    "raise_both": _Dance("raise_both"),
}
GAITS: tuple[str, ...] = ("walk", "jog", "slow_walk", "fast_walk", "stride", "stop_and_start")
DANCES: tuple[str, ...] = ("wave_both", "wave_left", "wave_right", "raise_both")
ACTIONS: tuple[str, ...] = GAITS + DANCES

# stop_and_start: walk, slow to a halt, stand, start again (seconds)
_SS_WALK, _SS_RAMP, _SS_STAND = 2.0, 0.8, 1.2
_SS_PERIOD = _SS_WALK + 2 * _SS_RAMP + _SS_STAND
_AMP_SD, _CAD_SD, _KNOT_S = 0.05, 0.03, 0.75


def action_speed(action: str) -> float:
    """Design mean forward speed of an action (m/s; stop_and_start while walking)."""
    return _spec(action).speed


def action_cadence(action: str) -> float:
    """Design cycle rate of an action (gait: strides per second; dance: cycles per second)."""
    return _spec(action).cadence


def _spec(action: str) -> _Gait | _Dance:
    try:
        return _SPECS[action]
    except KeyError:
        raise ValueError(f"unknown procedural action {action!r}; known: {list(ACTIONS)}") from None


def _stop_start_envelope(tau: np.ndarray) -> np.ndarray:
    """1 while walking, 0 while standing, smoothstep ramps (a 4.8 s cycle from tau = 0)."""
    u = np.mod(tau, _SS_PERIOD)
    down = 1.0 - smoothstep((u - _SS_WALK) / _SS_RAMP)
    up = smoothstep((u - _SS_WALK - _SS_RAMP - _SS_STAND) / _SS_RAMP)
    return np.where(u < _SS_WALK + _SS_RAMP + _SS_STAND, down, up)


def _bump(phi: np.ndarray, mu: float, kappa: float) -> np.ndarray:
    """Periodic bump with peak 1 at phase ``mu`` (von Mises shape)."""
    return np.exp(kappa * (np.cos(2 * np.pi * (phi - mu)) - 1.0))


def _envelope(spec: _Gait | _Dance, tau: np.ndarray) -> np.ndarray:
    if isinstance(spec, _Gait) and spec.stop_start:
        return _stop_start_envelope(tau)
    return np.ones_like(tau)


@dataclass
class _Frames:
    """One action evaluated on some frames: ZXY Euler angles and the root drivers."""

    euler: np.ndarray          # (n, 17, 3) radians, intrinsic ZXY (z, x, y)
    speed: np.ndarray          # (n,) m/s along +x
    sway: np.ndarray           # (n,) m along y
    lift: np.ndarray           # (n,) m, flight lift
    rise: np.ndarray           # (n, 2) m, heel rise of the left / right ankle at push-off


def _gait_frames(g: _Gait, phi: np.ndarray, env: np.ndarray, amp: np.ndarray,
                 cad: np.ndarray) -> _Frames:
    n = len(phi)
    J = JOINT_INDEX
    d = np.deg2rad
    e = env * amp                                  # oscillation scale
    v = g.speed * env * amp * cad                  # stride length grows with amplitude
    lean = d(1.0 + 2.7 * g.speed * env)            # forward lean grows with speed
    tilt = 0.25 * lean                             # anterior pelvic tilt
    ang = np.zeros((n, N_JOINTS, 3))               # (z, x, y) per joint
    rise = np.zeros((n, 2))
    for leg, (side, shift, sgn) in enumerate((("l", 0.0, 1.0), ("r", 0.5, -1.0))):
        p = phi + shift
        # heel off in the second half of stance, ankle highest at toe-off, then back
        u = np.mod(p, 1.0)
        rise[:, leg] = g.heel_rise * e * (smoothstep((u - 0.5 * g.stance) / (0.5 * g.stance))
                                          - smoothstep((u - g.stance) / 0.12))
        c = np.cos(2 * np.pi * (p - g.hip_peak))
        flex = env * g.hip_off + e * g.hip_amp * c
        knee = 3.0 + e * (g.knee_stance * _bump(p, g.stance_peak, g.stance_kappa)
                          + g.knee_swing * _bump(p, g.swing_peak, g.swing_kappa))
        ankle = e * (6.0 * _bump(p, 0.35 * g.stance / 0.62, 4.0)
                     - 18.0 * _bump(p, g.stance, 10.0))
        ang[:, J[f"{side}hip"], 0] = sgn * d(-3.0 * e * c)          # slight rotation
        ang[:, J[f"{side}hip"], 1] = sgn * d(2.0 + 2.0 * e * np.sin(2 * np.pi * p))
        ang[:, J[f"{side}hip"], 2] = -(d(flex) + tilt)              # compensate the tilt
        ang[:, J[f"{side}knee"], 2] = d(knee)
        ang[:, J[f"{side}ankle"], 2] = -d(ankle)
        sh = env * g.arm_off - e * g.arm_amp * c                    # counter to the legs
        ang[:, J[f"{side}shoulder"], 1] = sgn * d(6.0 + 2.0 * e)
        ang[:, J[f"{side}shoulder"], 2] = -d(sh)
        ang[:, J[f"{side}elbow"], 2] = -d(10.0 + env * (g.elbow - 10.0) - e * g.elbow_amp * c)
        ang[:, J[f"{side}wrist"], 2] = -d(5.0 * e * c)
    c = np.cos(2 * np.pi * phi)
    s = np.sin(2 * np.pi * phi)
    yaw = -d(g.yaw) * e * c                         # left side forward with the left leg
    ang[:, J["pelvis"], 0] = yaw
    ang[:, J["pelvis"], 1] = d(g.roll) * e * s      # stance side up
    ang[:, J["pelvis"], 2] = tilt
    ang[:, J["spine"], 0] = -0.6 * yaw              # the thorax counter-rotates
    ang[:, J["thorax"], 0] = -0.7 * yaw
    ang[:, J["spine"], 1] = -0.4 * d(g.roll) * e * s
    ang[:, J["spine"], 2] = 0.55 * lean - tilt       # the pelvis tilt is part of the lean
    ang[:, J["thorax"], 2] = 0.45 * lean
    ang[:, J["neck"], 2] = -0.6 * lean              # eyes to the horizon
    ang[:, J["head"], 2] = -0.2 * lean + d(2.0) * e * np.cos(4 * np.pi * phi)
    sway = g.sway * e * s
    lift = np.zeros(n)
    if g.flight > 0:
        # both feet off the floor between one foot's toe-off and the other's heel strike
        u = np.mod(phi, 0.5)
        w = 0.5 - g.stance
        inside = u > g.stance
        lift = np.where(inside, g.flight * e * np.sin(np.pi * (u - g.stance) / w) ** 2, 0.0)
    return _Frames(ang, v, sway, lift, rise)


def _dance_frames(dn: _Dance, phi: np.ndarray, amp: np.ndarray) -> _Frames:
    n = len(phi)
    J = JOINT_INDEX
    d = np.deg2rad
    c = np.cos(2 * np.pi * phi)
    c2 = np.cos(4 * np.pi * phi)
    ang = np.zeros((n, N_JOINTS, 3))
    # light knee bob twice per cycle; hips flex half as much so the feet stay under the body
    knee = 4.0 + 6.0 * amp * 0.5 * (1.0 - c2)
    for side, sgn in (("l", 1.0), ("r", -1.0)):
        ang[:, J[f"{side}hip"], 1] = sgn * d(3.0)
        ang[:, J[f"{side}hip"], 2] = -d(0.5 * knee)
        ang[:, J[f"{side}knee"], 2] = d(knee)
        ang[:, J[f"{side}ankle"], 2] = -d(0.5 * knee)
    ang[:, J["spine"], 1] = d(3.0) * amp * np.sin(2 * np.pi * phi)  # side sway of the trunk
    ang[:, J["thorax"], 2] = d(2.0)

    def sideways(side: str, sgn: float, scale: np.ndarray) -> None:
        # 25..165 degrees of abduction, arm rising sideways and lowering
        abd = 95.0 - 70.0 * scale * c
        ang[:, J[f"{side}shoulder"], 1] = sgn * d(abd)
        ang[:, J[f"{side}shoulder"], 2] = -d(10.0)
        ang[:, J[f"{side}elbow"], 2] = -d(15.0 + 15.0 * 0.5 * (1.0 - c))

    def forward(side: str, sgn: float, scale: np.ndarray) -> None:
        # arm raised in front to overhead and lowered
        ang[:, J[f"{side}shoulder"], 1] = sgn * d(10.0)
        ang[:, J[f"{side}shoulder"], 2] = -d(90.0 - 75.0 * scale * c)
        ang[:, J[f"{side}elbow"], 2] = -d(10.0)

    def low(side: str, sgn: float) -> None:
        # relaxed arm at the side, small swing
        ang[:, J[f"{side}shoulder"], 1] = sgn * d(15.0 + 5.0 * amp * c)
        ang[:, J[f"{side}shoulder"], 2] = -d(5.0 * amp * np.sin(2 * np.pi * phi))
        ang[:, J[f"{side}elbow"], 2] = -d(20.0)

    if dn.arms == "wave_both":
        sideways("l", 1.0, amp)
        sideways("r", -1.0, amp)
    elif dn.arms == "wave_left":
        sideways("l", 1.0, amp)
        low("r", -1.0)
    elif dn.arms == "wave_right":
        low("l", 1.0)
        sideways("r", -1.0, amp)
    elif dn.arms == "raise_both":
        forward("l", 1.0, amp)
        forward("r", -1.0, amp)
    else:  # pragma: no cover - guarded by _SPECS
        raise ValueError(f"unknown dance {dn.arms!r}")
    return _Frames(ang, np.zeros(n), 0.01 * amp * np.sin(2 * np.pi * phi), np.zeros(n),
                   np.zeros((n, 2)))


def _variation(rng: np.random.Generator, duration: float, sd: float, t: np.ndarray) -> np.ndarray:
    """1 + smooth zero-mean noise of standard deviation ``sd``.

    A local (PCHIP) cubic through knots every 0.75 s, the knot values drawn in time order, so
    the first seconds of a longer clip equal a shorter clip of the same seed.
    """
    n_knots = max(4, int(np.ceil(duration / _KNOT_S)) + 3)
    knots = (np.arange(n_knots) - 1) * _KNOT_S
    vals = rng.standard_normal(n_knots)
    return 1.0 + sd * PchipInterpolator(knots, vals)(t)


def _euler_to_rotation(euler: np.ndarray) -> Rotation:
    return Rotation.from_euler("ZXY", euler.reshape(-1, 3))


# ----------------------------------------------------------------------------------- sequence
def procedural_sequence(
    segments: list[tuple[str, int]],
    fps: float = 30.0,
    body: BodyParams = BodyParams(),
    seed: int = 0,
    transition_frames: int = 15,
    phase: float = 0.0,
) -> Motion:
    """Actions joined by smooth transitions (test sequences, the paper's T2).

    Parameters
    ----------
    segments : list of (action, n_frames)
        Actions of ``ACTIONS`` in order; every segment after the first needs at least
        ``transition_frames`` frames.
    fps : float
    body : BodyParams
        Proportions of the subject.
    seed : int
        Seeds the amplitude / cadence variation (same seed, same motion).
    transition_frames : int
        Length of each transition, frames; the first ``transition_frames`` frames of segment
        s >= 1 blend action s-1 into action s (slerp per joint, smoothstep weight) and are
        **labelled with action s, the action being entered**.
    phase : float
        Gait phase (cycles) of the first frame.

    Returns
    -------
    Motion with per-frame ``labels``; ``transition_intervals(motion.labels,
    transition_frames)`` gives the transition frames.
    """
    if not segments:
        raise ValueError("procedural_sequence: no segments")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"procedural_sequence: fps must be positive, got {fps}")
    if int(transition_frames) != transition_frames or transition_frames < 0:
        raise ValueError(f"procedural_sequence: transition_frames must be an integer >= 0, "
                         f"got {transition_frames}")
    tf = int(transition_frames)
    specs, lengths = [], []
    for k, seg in enumerate(segments):
        try:
            action, n = seg
        except (TypeError, ValueError):
            raise ValueError(f"procedural_sequence: segment {k} must be (action, n_frames), "
                             f"got {seg!r}") from None
        specs.append(_spec(action))
        if int(n) != n or n < 1:
            raise ValueError(f"procedural_sequence: segment {k} ({action}) needs a positive "
                             f"integer frame count, got {n!r}")
        if k > 0 and n < tf:
            raise ValueError(f"procedural_sequence: segment {k} ({action}) has {n} frames, "
                             f"fewer than transition_frames={tf}")
        lengths.append(int(n))
    starts = np.concatenate([[0], np.cumsum(lengths)])
    total = int(starts[-1])
    t = np.arange(total) / fps
    amp_rng, cad_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    amp = _variation(amp_rng, total / fps, _AMP_SD, t)
    cad = _variation(cad_rng, total / fps, _CAD_SD, t)

    # blend weights: W[s, k] weight of segment s's action at frame k
    W = np.zeros((len(segments), total))
    for s in range(len(segments)):
        W[s, starts[s]:starts[s + 1]] = 1.0
        if s > 0 and tf > 0:
            k = np.arange(starts[s], starts[s] + tf)
            w = smoothstep((k - starts[s] + 1) / (tf + 1))
            W[s, k] = w
            W[s - 1, k] = 1.0 - w
    # active frames of each segment: its own plus the next transition window
    active = [np.flatnonzero(W[s] > 0) for s in range(len(segments))]
    tau = [(active[s] - starts[s]) / fps for s in range(len(segments))]

    # shared phase: integrate the blended cadence (continuous through transitions)
    freq = np.zeros(total)
    for s, spec in enumerate(specs):
        freq[active[s]] += W[s, active[s]] * spec.cadence * _envelope(spec, tau[s])
    freq *= cad
    phi = phase + np.concatenate([[0.0], np.cumsum(freq[:-1]) / fps])

    quat = np.zeros((total, N_JOINTS, 4))
    filled = np.zeros(total, dtype=bool)
    speed = np.zeros(total)
    sway = np.zeros(total)
    lift = np.zeros(total)
    rise = np.zeros((total, 2))
    for s, spec in enumerate(specs):
        idx = active[s]
        if isinstance(spec, _Gait):
            fr = _gait_frames(spec, phi[idx], _envelope(spec, tau[s]), amp[idx], cad[idx])
        else:
            fr = _dance_frames(spec, phi[idx], amp[idx])
        w = W[s, idx]
        speed[idx] += w * fr.speed
        sway[idx] += w * fr.sway
        lift[idx] += w * fr.lift
        rise[idx] += w[:, None] * fr.rise
        q_s = _euler_to_rotation(fr.euler).as_quat().reshape(len(idx), N_JOINTS, 4)
        blend = filled[idx]                 # transition frames: they hold action s-1 already
        quat[idx[~blend]] = q_s[~blend]
        if blend.any():
            k = idx[blend]
            r0 = Rotation.from_quat(quat[k].reshape(-1, 4))
            r1 = Rotation.from_quat(q_s[blend].reshape(-1, 4))
            r = slerp_pairs(r0, r1, np.repeat(W[s, k], N_JOINTS))
            quat[k] = r.as_quat().reshape(len(k), N_JOINTS, 4)
        filled[idx] = True
    poses = Rotation.from_quat(quat.reshape(-1, 4)).as_rotvec().reshape(total, POSE_DIM)

    skel = body_skeleton(body)
    rel = forward_kinematics(skel, poses)
    ankles = rel[:, [JOINT_INDEX["lankle"], JOINT_INDEX["rankle"]], 2]
    # the supporting leg is the one that holds the pelvis highest: its ankle stands at
    # ankle_height (raised by the heel rise at push-off); in flight both feet leave the floor
    support = (body.ankle_height + rise - ankles).max(axis=1)
    root = np.zeros((total, 3))
    root[:, 0] = np.concatenate([[0.0], np.cumsum(speed[:-1]) / fps])
    root[:, 1] = sway
    root[:, 2] = support + lift
    labels = [str(a) for (a, n) in segments for _ in range(int(n))]
    name = "+".join(a for a, _ in segments)
    return Motion(skel, poses, root, float(fps), name=f"procedural:{name}", labels=labels)


def procedural_motion(
    action: str,
    n_frames: int,
    fps: float = 30.0,
    body: BodyParams = BodyParams(),
    seed: int = 0,
    phase: float = 0.0,
) -> Motion:
    """One procedural action.

    Parameters
    ----------
    action : str
        One of ``ACTIONS``.
    n_frames : int
    fps : float
    body : BodyParams
    seed : int
        Seeds the cycle-to-cycle variation of amplitude and cadence.
    phase : float
        Gait phase (cycles, 0 = left heel strike) of the first frame.

    Returns
    -------
    Motion, root advancing along +x at ``action_speed(action)`` on average, the supporting
    ankle at ``body.ankle_height`` (raised by the heel rise at push-off; both feet off the
    floor in the jog's flight phases), labels = the action name.
    """
    motion = procedural_sequence([(action, n_frames)], fps=fps, body=body, seed=seed,
                                 transition_frames=0, phase=phase)
    motion.name = f"procedural:{action}"
    return motion


def transition_intervals(labels: list[str], transition_frames: int = 15) -> list[tuple[int, int]]:
    """[start, stop) frames of the transitions of a ``procedural_sequence``.

    A transition starts at every frame whose label differs from the previous frame's (the
    transition frames carry the label of the action being entered) and lasts
    ``transition_frames`` frames, cut at the next label change or the end. Two consecutive
    segments of the same action have no transition (nothing changes).
    """
    labels = list(labels)
    changes = [k for k in range(1, len(labels)) if labels[k] != labels[k - 1]]
    bounds = changes + [len(labels)]
    return [(k, min(k + int(transition_frames), bounds[m + 1])) for m, k in enumerate(changes)]

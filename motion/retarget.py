"""Source skeletons (what the mocap readers return) and their mapping onto the canonical skeleton.

Every reader (``motion/bvh.py``, ``motion/asf_amc.py``, ``motion/cmu_mat.py``) returns a
:class:`SourceMotion` on a :class:`SourceSkeleton`: a BVH-style joint hierarchy (joint names,
parents, rest offsets in metres, the channel layout of a frame row) with per-frame local joint
rotations (quaternions, scipy order x y z w) and local translations. ASF/AMC is converted into
the same hierarchy (one joint at the start of every bone, plus an end joint at the tip of every
leaf bone), with the Acclaim bone axis ``C`` kept as a per-joint pre-rotation.

The mapping onto the canonical 17 joints (``motion/skeleton.py``) has three parts:

1. a *naming* (:data:`NAMINGS`): which source joint stands for each canonical joint, the file
   length unit and the known defects of that family of files;
2. a per-subject canonical :class:`~motion.skeleton.Skeleton` (:func:`canonical_skeleton`);
3. per-frame canonical local rotations fitted so that canonical forward kinematics reproduces
   the source's mapped joint positions (:func:`fit_poses`).

Decisions (the paper is silent on them)
---------------------------------------
- **One rest template for every subject**, so that the same posture gives the same 51-D pose
  whatever the source (the GPDM is trained on one subject and tested on others): legs straight
  down, spine, neck and head straight up, arms hanging straight down, as the procedural body
  (``motion/procedural.py``) has it. Only the bone lengths, and the shape of the pelvis triangle
  (hips, spine) and of the thorax triangle (neck, shoulders), come from the subject; the two
  triangles are expressed in the frame whose y axis runs from the right to the left joint and
  whose z axis points up the body, so that the rest pose faces +x.
- **Rotations from positions only**: the pelvis and thorax (three children each) get the
  rotation that best aligns their rest triangle with the source (Kabsch); every single-child
  joint gets the *swing* (shortest-arc) rotation that points its bone at the source child; leaf
  joints (ankles, wrists, head) get the identity. A swing is singular where the bone points
  opposite its reference direction, so the shoulders swing from the T-pose direction (arm
  straight out sideways, whose opposite, the arm across the chest, is out of reach) and then
  turn to the hanging rest by a constant 90 degrees: raised arms stay well defined (their
  rotation vectors come near pi, kept continuous over time by ``continuous_rotvecs``). The
  twist about a bone is not observable from joint positions, changes no joint position and no
  capsule of the body model, so it is left out; this makes the pose a function of the 17
  positions, identical in meaning for BVH, ASF and Bandai sources, whose local joint frames
  disagree.
- **neck / head**: "neck" is the base of the head segment and "head" its tip (CMU: the Head
  joint and the Head end site; ASF: start and end of the ``head`` bone). Bandai Namco's end
  sites have zero length, so there "neck" is the Neck joint and "head" the Head joint.
- **Rest geometry**: CMU files (BVH and ASF) have a usable zero-rotation rest pose (a T-pose with
  world-aligned joint frames), so their bone lengths and triangles come from it and the skeleton
  is the same for every clip of a subject. Bandai Namco's zero-rotation pose is not a body posture (its joint frames point
  along the bones), so its skeleton comes from the clip's median geometry of the parts that
  are rigid in the source, with the clavicles pointing straight out sideways at rest: every
  Bandai file then gets the same skeleton (the dataset's proportion alignment), whatever its
  arm motion.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from hulltrack.motion.resample import continuous_rotvecs
from hulltrack.motion.skeleton import (
    JOINT_INDEX,
    JOINTS,
    N_JOINTS,
    PARENTS,
    POSE_DIM,
    Motion,
    Skeleton,
)

# metres per CMU length unit: ASF "length 0.45" means 1 unit = 1/0.45 inch (also cgspeed BVH)
CMU_UNIT = 0.0254 / 0.45
# a Y-up source (x left, y up, z forward for CMU) to the world (x forward, y left, z up):
# world = Y_UP_TO_WORLD @ source; a cyclic permutation, so a proper rotation
Y_UP_TO_WORLD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

_AXIS = {"X": 0, "Y": 1, "Z": 2}


# --------------------------------------------------------------------------- source hierarchy


@dataclass(frozen=True)
class SourceSkeleton:
    """A source joint hierarchy, in the source's own axes.

    Attributes
    ----------
    name : str
        The file it came from, for messages.
    joints : tuple of str
        Joint names in topological order (every parent before its children). End sites are
        joints without channels, named ``<parent>_end``.
    parents : tuple of int
        Parent index of each joint, -1 for the root.
    offsets : (J, 3) array
        Rest offset of each joint from its parent, metres, in the parent's frame.
    channels : tuple of tuple of str
        BVH channel names per joint (``Xposition`` ... ``Zrotation``), in the order their
        rotations compose.
    columns : tuple of tuple of int
        Column of each of those channels in a frame row.
    n_columns : int
        Values per frame row.
    unit : float
        Metres per file length unit (position channels are scaled by it).
    angle_scale : float
        Radians per file angle unit.
    euler : {"intrinsic", "extrinsic"}
        BVH composes rotation channels intrinsically in the listed order (R = R1 R2 R3);
        Acclaim ASF/AMC extrinsically (R = R3 R2 R1: x first for "rx ry rz").
    axes : (J, 4) array or None
        Acclaim bone axis C per joint (quaternion); the local rotation is C M C^-1.
    to_world : (3, 3) array
        Source axes to world axes (metres, z up).
    """

    name: str
    joints: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    columns: tuple[tuple[int, ...], ...]
    n_columns: int
    unit: float = 1.0
    angle_scale: float = np.pi / 180.0
    euler: str = "intrinsic"
    axes: np.ndarray | None = None
    to_world: np.ndarray = field(default_factory=lambda: Y_UP_TO_WORLD.copy())

    def __post_init__(self) -> None:
        n = len(self.joints)
        if not (len(self.parents) == len(self.channels) == len(self.columns) == n):
            raise ValueError(f"{self.name}: inconsistent joint tables")
        if any(p >= j for j, p in enumerate(self.parents)):
            raise ValueError(f"{self.name}: joints are not in topological order")
        if len(set(self.joints)) != n:
            raise ValueError(f"{self.name}: duplicate joint names")
        object.__setattr__(self, "offsets", np.asarray(self.offsets, dtype=np.float64))

    def index(self, name: str) -> int:
        """Index of a joint by name."""
        return self.joints.index(name)

    def rest_positions(self) -> np.ndarray:
        """(J, 3) world positions of the zero-rotation pose, root at the origin."""
        pos = np.zeros((len(self.joints), 3))
        for j, p in enumerate(self.parents):
            if p >= 0:
                pos[j] = pos[p] + self.offsets[j]
        return pos @ self.to_world.T


@dataclass
class SourceMotion:
    """Per-frame local joint transforms of a source clip.

    Attributes
    ----------
    skeleton : SourceSkeleton
    quats : (T, J, 4) local rotations (scipy quaternion order x y z w), source axes
    translations : (T, J, 3) local translations, metres (the offset, or the joint's position
        channels, which replace it)
    fps : float
    frames : (T,) int
        Frame number of each row in the source file, counted from 0 (rows may have been
        dropped, so times are ``frames / fps``).
    values : (T, C) array
        The raw channel values (file units), kept for checks against other packagings.
    name : str
    """

    skeleton: SourceSkeleton
    quats: np.ndarray
    translations: np.ndarray
    fps: float
    frames: np.ndarray
    values: np.ndarray
    name: str = "source"

    def __len__(self) -> int:
        return len(self.quats)

    def rotations(self, joint: str | int | None = None) -> Rotation:
        """Local rotations as a scipy Rotation: (T,) of one joint, or (T, J) of all."""
        if joint is None:
            return Rotation.from_quat(self.quats)
        j = self.skeleton.index(joint) if isinstance(joint, str) else joint
        return Rotation.from_quat(self.quats[:, j])

    def times(self) -> np.ndarray:
        """(T,) time of every row in seconds."""
        return np.asarray(self.frames, dtype=np.float64) / self.fps

    def select(self, keep: np.ndarray) -> SourceMotion:
        """The rows selected by a boolean mask or index array."""
        return SourceMotion(self.skeleton, self.quats[keep], self.translations[keep], self.fps,
                            self.frames[keep], self.values[keep], self.name)


def decode_channels(
    skeleton: SourceSkeleton,
    values: np.ndarray,
    fps: float,
    name: str,
    frames: np.ndarray | None = None,
) -> SourceMotion:
    """Turn a (T, C) matrix of channel values (file units) into local joint transforms."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != skeleton.n_columns:
        raise ValueError(f"{name}: expected {skeleton.n_columns} channels per frame, "
                         f"got shape {values.shape}")
    t, n = len(values), len(skeleton.joints)
    trans = np.broadcast_to(skeleton.offsets, (t, n, 3)).copy()
    quats = np.zeros((t, n, 4))
    quats[..., 3] = 1.0
    for j in range(n):
        rot_axes, rot_cols = [], []
        for ch, col in zip(skeleton.channels[j], skeleton.columns[j]):
            kind = ch[1:]
            if kind == "position":
                trans[:, j, _AXIS[ch[0]]] = values[:, col] * skeleton.unit
            elif kind == "rotation":
                rot_axes.append(ch[0])
                rot_cols.append(col)
            else:  # guarded by the readers; a last check for hand-built skeletons
                raise ValueError(f"{name}: joint {skeleton.joints[j]}: unknown channel {ch!r}")
        if rot_axes:
            seq = "".join(rot_axes)
            seq = seq.upper() if skeleton.euler == "intrinsic" else seq.lower()
            rot = Rotation.from_euler(seq, values[:, rot_cols] * skeleton.angle_scale)
        else:
            rot = Rotation.identity(t)
        if skeleton.axes is not None and rot_axes and abs(skeleton.axes[j][3]) < 1.0 - 1e-15:
            c = Rotation.from_quat(skeleton.axes[j])  # (an identity axis changes nothing)
            rot = c * rot * c.inv()
        quats[:, j] = rot.as_quat()
    if frames is None:
        frames = np.arange(t)
    return SourceMotion(skeleton, quats, trans, float(fps), np.asarray(frames), values, name)


def source_forward_kinematics(motion: SourceMotion) -> tuple[np.ndarray, np.ndarray]:
    """World positions and global rotations of every source joint.

    Returns
    -------
    positions : (T, J, 3) metres, world axes (z up)
    rotations : (T, J, 4) global joint rotations (quaternions), source axes
    """
    skel = motion.skeleton
    t, n = len(motion), len(skel.joints)
    pos = np.zeros((t, n, 3))
    glob = np.zeros((t, n, 4))
    local = Rotation.from_quat(motion.quats.reshape(-1, 4)).as_matrix().reshape(t, n, 3, 3)
    gmat = np.zeros((t, n, 3, 3))
    for j, p in enumerate(skel.parents):  # joints are few; every step is vectorized over frames
        if p < 0:
            gmat[:, j] = local[:, j]
            pos[:, j] = motion.translations[:, j]
        else:
            gmat[:, j] = gmat[:, p] @ local[:, j]
            pos[:, j] = pos[:, p] + np.einsum("tab,tb->ta", gmat[:, p], motion.translations[:, j])
    glob = Rotation.from_matrix(gmat.reshape(-1, 3, 3)).as_quat().reshape(t, n, 4)
    return pos @ skel.to_world.T, glob


# --------------------------------------------------------------------------- namings


@dataclass(frozen=True)
class Naming:
    """A family of source files: joint names, units and known defects.

    Attributes
    ----------
    name : str
    joint_map : dict canonical joint -> source joint name
    unit : float
        Metres per length unit of the files (None: the file says, as ASF does).
    drop_first_frame : bool
        Frame 0 is a T-pose the conversion inserted (data README section 2).
    rest : {"zero", "median"}
        Where the canonical skeleton's geometry comes from (module docstring).
    clavicles : (str, str) or None
        For ``rest == "median"``: the source joints at the inner end of the left and right
        clavicle. The rest thorax frame is then taken from them (they are rigid with the
        thorax, the shoulders are not) and the clavicles point straight out sideways at rest,
        so that every clip of the family gets the same skeleton whatever its arm motion.
    """

    name: str
    joint_map: dict[str, str]
    unit: float | None
    drop_first_frame: bool = False
    rest: str = "zero"
    clavicles: tuple[str, str] | None = None


def _lr(table: dict[str, str], left: str, right: str) -> dict[str, str]:
    """Expand {"hip": "{}UpLeg"}-style templates into l/r canonical entries."""
    out = {}
    for k, v in table.items():
        out["l" + k] = v.format(left)
        out["r" + k] = v.format(right)
    return out


NAMINGS: tuple[Naming, ...] = (
    # cgspeed MotionBuilder-friendly CMU BVH (motion-viewer copies: subjects 2, 5, 7, 8, 9)
    Naming(
        "cmu_motionbuilder",
        {"pelvis": "Hips", "spine": "Spine", "thorax": "Spine1", "neck": "Head",
         "head": "Head_end",
         **_lr({"hip": "{}UpLeg", "knee": "{}Leg", "ankle": "{}Foot", "shoulder": "{}Arm",
                "elbow": "{}ForeArm", "wrist": "{}Hand"}, "Left", "Right")},
        CMU_UNIT, drop_first_frame=True),
    # cgspeed 3ds Max-friendly CMU BVH (subject 131)
    Naming(
        "cmu_3dsmax",
        {"pelvis": "Hips", "spine": "Chest", "thorax": "Chest2", "neck": "Head",
         "head": "Head_end",
         **_lr({"hip": "{}Hip", "knee": "{}Knee", "ankle": "{}Ankle", "shoulder": "{}Shoulder",
                "elbow": "{}Elbow", "wrist": "{}Wrist"}, "Left", "Right")},
        CMU_UNIT),
    # CMU Acclaim ASF/AMC: a joint sits at the start of its bone
    Naming(
        "cmu_acclaim",
        {"pelvis": "root", "spine": "upperback", "thorax": "lowerneck", "neck": "head",
         "head": "head_end",
         **_lr({"hip": "{}femur", "knee": "{}tibia", "ankle": "{}foot", "shoulder": "{}humerus",
                "elbow": "{}radius", "wrist": "{}wrist"}, "l", "r")},
        None),
    # Bandai Namco Research Motion Dataset (22 joints, cm)
    Naming(
        "bandai_namco",
        {"pelvis": "Hips", "spine": "Spine", "thorax": "Chest", "neck": "Neck", "head": "Head",
         **_lr({"hip": "UpperLeg_{}", "knee": "LowerLeg_{}", "ankle": "Foot_{}",
                "shoulder": "UpperArm_{}", "elbow": "LowerArm_{}", "wrist": "Hand_{}"},
               "L", "R")},
        0.01, rest="median", clavicles=("Shoulder_L", "Shoulder_R")),
)
NAMING_BY_NAME = {n.name: n for n in NAMINGS}


def detect_naming(joint_names: tuple[str, ...] | list[str], source: str | Path) -> Naming:
    """The naming whose 17 mapped joints all occur in ``joint_names``.

    Raises
    ------
    ValueError
        Naming ``source`` and, for the closest known naming, the joints it lacks.
    """
    names = set(joint_names)
    best, best_missing = None, None
    for naming in NAMINGS:
        missing = [v for v in (*naming.joint_map.values(), *(naming.clavicles or ()))
                   if v not in names]
        if not missing:
            return naming
        if best_missing is None or len(missing) < len(best_missing):
            best, best_missing = naming, missing
    raise ValueError(
        f"{source}: unknown skeleton naming; closest is {best.name!r}, which lacks joints "
        f"{', '.join(best_missing)} (known namings: {', '.join(n.name for n in NAMINGS)})")


# --------------------------------------------------------------------------- canonical side

_CHILDREN: tuple[tuple[int, ...], ...] = tuple(
    tuple(c for c, p in enumerate(PARENTS) if p == j) for j in range(N_JOINTS))
_J = JOINT_INDEX
# unit rest direction of every bone that is not part of a triangle (module docstring)
_TEMPLATE_DIRECTIONS = {
    "lknee": (0, 0, -1), "lankle": (0, 0, -1), "rknee": (0, 0, -1), "rankle": (0, 0, -1),
    "thorax": (0, 0, 1), "head": (0, 0, 1),
    "lelbow": (0, 0, -1), "lwrist": (0, 0, -1), "relbow": (0, 0, -1), "rwrist": (0, 0, -1),
}
# joints whose swing is taken from another reference direction than their rest bone (the
# swing's singular direction is the opposite of the reference): arms straight out sideways
_SWING_REFERENCE = {"lshoulder": (0.0, 1.0, 0.0), "rshoulder": (0.0, -1.0, 0.0)}
# the two triangles: parent, (left joint, right joint), up-the-body joint
_TRIANGLES = (("pelvis", ("lhip", "rhip"), "spine"), ("thorax", ("lshoulder", "rshoulder"), "neck"))


def _body_frames(pos: np.ndarray, parent: str, lr: tuple[str, str], up: str) -> np.ndarray:
    """(T, 3, 3) frames (columns x fwd, y left, z up) of a triangle of joints."""
    y = pos[:, _J[lr[0]]] - pos[:, _J[lr[1]]]
    y /= np.linalg.norm(y, axis=-1, keepdims=True)
    z = pos[:, _J[up]] - pos[:, _J[parent]]
    z = z - np.sum(z * y, axis=-1, keepdims=True) * y
    z /= np.linalg.norm(z, axis=-1, keepdims=True)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)


def canonical_skeleton(
    positions: np.ndarray, name: str = "subject", clavicles: np.ndarray | None = None
) -> Skeleton:
    """The canonical Skeleton of a subject from its joint positions (the rest template).

    Parameters
    ----------
    positions : (17, 3) or (T, 17, 3)
        Canonical joint positions (metres, world axes) of a rest pose, or of many frames (the
        geometry is then the median over frames).
    name : str
    clavicles : (2, 3) or (T, 2, 3), optional
        Inner ends of the left and right clavicle. When given, the thorax frame comes from
        them instead of from the shoulders, and each shoulder sits at its clavicle length
        straight out sideways from the clavicle's inner end (``Naming.clavicles``).

    Returns
    -------
    Skeleton
        Legs down, spine/neck/head up, arms hanging down, with the subject's bone
        lengths and its pelvis and thorax triangles in an upright frame facing +x.
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim == 2:
        pos = pos[None]
    if pos.shape[1:] != (N_JOINTS, 3) or not np.all(np.isfinite(pos)):
        raise ValueError(f"skeleton {name!r}: positions must be finite (T, 17, 3), got {pos.shape}")
    off = np.zeros((N_JOINTS, 3))
    for joint, d in _TEMPLATE_DIRECTIONS.items():
        j = _J[joint]
        length = np.median(np.linalg.norm(pos[:, j] - pos[:, PARENTS[j]], axis=-1))
        off[j] = length * np.asarray(d, dtype=np.float64)
    for parent, lr, up in _TRIANGLES:
        frames = _body_frames(pos, parent, lr, up)
        for child in (*lr, up):
            v = pos[:, _J[child]] - pos[:, _J[parent]]
            off[_J[child]] = np.median(np.einsum("tab,ta->tb", frames, v), axis=0)
    if clavicles is not None:
        clav = np.asarray(clavicles, dtype=np.float64).reshape(-1, 2, 3)
        if len(clav) != len(pos) or not np.all(np.isfinite(clav)):
            raise ValueError(f"skeleton {name!r}: clavicles must be finite (T, 2, 3)")
        aug = pos.copy()
        aug[:, _J["lshoulder"]], aug[:, _J["rshoulder"]] = clav[:, 0], clav[:, 1]
        frames = _body_frames(aug, "thorax", ("lshoulder", "rshoulder"), "neck")
        th = pos[:, _J["thorax"]]
        off[_J["neck"]] = np.median(np.einsum("tab,ta->tb", frames, pos[:, _J["neck"]] - th), 0)
        for side, joint, sign in ((0, "lshoulder", 1.0), (1, "rshoulder", -1.0)):
            base = np.median(np.einsum("tab,ta->tb", frames, clav[:, side] - th), axis=0)
            length = np.median(np.linalg.norm(pos[:, _J[joint]] - clav[:, side], axis=-1))
            off[_J[joint]] = base + sign * length * np.array([0.0, 1.0, 0.0])
    return Skeleton(off, name)


def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations R minimising sum_i |R a_i - b[t, i]|^2.

    scipy's ``Rotation.align_vectors`` solves one frame at a time; this is the same SVD
    solution batched over frames. a : (n, 3), b : (T, n, 3).
    """
    h = np.einsum("ni,tnj->tij", a, b)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    fix = np.ones((len(b), 3))
    fix[:, 2] = np.where(d == 0, 1.0, d)
    return np.swapaxes(vt, -1, -2) @ (fix[:, :, None] * np.swapaxes(u, -1, -2))


def _swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T, 3) rotation vectors of the shortest-arc rotations taking direction a (3,) to b (T, 3).

    The batched form of ``Rotation.align_vectors`` with a single vector pair.
    """
    a = a / np.linalg.norm(a)
    bn = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-300)
    axis = np.cross(a, bn)
    s = np.linalg.norm(axis, axis=-1)
    c = bn @ a
    angle = np.arctan2(s, c)
    rv = np.zeros_like(bn)
    ok = s > 1e-12
    rv[ok] = axis[ok] / s[ok, None] * angle[ok, None]
    flip = ~ok & (c < 0)
    if np.any(flip):  # opposite directions: any axis perpendicular to a
        perp = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0.0, 1.0, 0.0])
        rv[flip] = perp / np.linalg.norm(perp) * np.pi
    return rv


def fit_poses(skeleton: Skeleton, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Canonical poses whose forward kinematics reproduce target joint positions.

    Parameters
    ----------
    skeleton : Skeleton
    targets : (T, 17, 3) world joint positions (metres).

    Returns
    -------
    poses : (T, 51) local rotation vectors, continuous over time (``continuous_rotvecs``)
    root : (T, 3) root translations (the targets' pelvis minus the skeleton's pelvis offset)

    Notes
    -----
    Joints are solved parent first, each from the already placed (canonical) parent position,
    so a bone-length mismatch upstream is not passed on as a direction error: the pelvis and
    thorax by Kabsch on their three children, single-child joints by the swing rotation, leaf
    joints identity (module docstring).
    """
    tgt = np.asarray(targets, dtype=np.float64)
    if tgt.ndim != 3 or tgt.shape[1:] != (N_JOINTS, 3):
        raise ValueError(f"targets must be (T, 17, 3), got {tgt.shape}")
    t = len(tgt)
    off = skeleton.offsets
    glob = np.zeros((t, N_JOINTS, 3, 3))
    local = np.zeros((t, N_JOINTS, 3))
    pos = np.zeros((t, N_JOINTS, 3))
    pos[:, 0] = tgt[:, 0]
    eye = np.broadcast_to(np.eye(3), (t, 3, 3))
    for j in range(N_JOINTS):
        gp = eye if PARENTS[j] < 0 else glob[:, PARENTS[j]]
        kids = _CHILDREN[j]
        if len(kids) >= 2:
            v = np.einsum("tba,tnb->tna", gp, tgt[:, kids] - pos[:, j, None])
            rmat = _kabsch(off[list(kids)], v)
            local[:, j] = Rotation.from_matrix(rmat).as_rotvec()
        elif len(kids) == 1:
            v = np.einsum("tba,tb->ta", gp, tgt[:, kids[0]] - pos[:, j])
            ref = _SWING_REFERENCE.get(JOINTS[j])
            if ref is None:
                rmat = Rotation.from_rotvec(_swing(off[kids[0]], v)).as_matrix()
            else:  # swing from the reference, then the constant turn reference -> rest bone
                to_ref = Rotation.from_rotvec(_swing(off[kids[0]], np.asarray(ref)[None]))
                rmat = (Rotation.from_rotvec(_swing(np.asarray(ref), v)) * to_ref).as_matrix()
            local[:, j] = Rotation.from_matrix(rmat).as_rotvec()
        else:
            rmat = eye
        glob[:, j] = gp @ rmat
        for k in kids:
            pos[:, k] = pos[:, j] + glob[:, j] @ off[k]
    poses = continuous_rotvecs(local).reshape(t, POSE_DIM)
    return poses, tgt[:, 0] - off[0]


# --------------------------------------------------------------------------- source -> canonical


@dataclass
class Retargeted:
    """A source clip on the canonical skeleton, at the source's own frame times.

    Attributes
    ----------
    motion : Motion
        Canonical motion at the source rate (rows as in the source, gaps possible).
    times : (T,) seconds of every row (``frames / fps`` of the source)
    targets : (T, 17, 3) the source's mapped joint positions, world axes
    naming : Naming
    """

    motion: Motion
    times: np.ndarray
    targets: np.ndarray
    naming: Naming

    def errors(self) -> np.ndarray:
        """(T, 17) distance (metres) between canonical FK and the source's mapped joints."""
        return np.linalg.norm(self.motion.positions() - self.targets, axis=-1)


def mapped_positions(motion: SourceMotion, naming: Naming) -> np.ndarray:
    """(T, 17, 3) world positions of the source joints that stand for the canonical ones."""
    pos, _ = source_forward_kinematics(motion)
    idx = [motion.skeleton.index(naming.joint_map[j]) for j in JOINTS]
    return pos[:, idx]


def source_rest_targets(skeleton: SourceSkeleton, naming: Naming) -> np.ndarray:
    """(17, 3) mapped joint positions of the source's zero-rotation pose."""
    rest = skeleton.rest_positions()
    return rest[[skeleton.index(naming.joint_map[j]) for j in JOINTS]]


def retarget(
    motion: SourceMotion,
    naming: Naming | None = None,
    skeleton: Skeleton | None = None,
    skeleton_name: str | None = None,
) -> Retargeted:
    """Map a source clip onto the canonical 17-joint skeleton.

    Parameters
    ----------
    motion : SourceMotion
    naming : Naming, optional
        Detected from the joint names when omitted (ValueError naming the file and the
        missing joints when no naming fits).
    skeleton : Skeleton, optional
        Reuse a canonical skeleton (e.g. the subject's, from another clip); by default built
        from the source rest pose (``naming.rest == "zero"``) or the clip's median geometry.
    skeleton_name : str, optional
    """
    src = motion.skeleton
    if naming is None:
        naming = detect_naming(src.joints, src.name)
    else:
        missing = [v for v in (*naming.joint_map.values(), *(naming.clavicles or ()))
                   if v not in src.joints]
        if missing:
            raise ValueError(f"{src.name}: naming {naming.name!r} needs joints "
                             f"{', '.join(missing)}, which the skeleton lacks")
    if len(motion) == 0:
        raise ValueError(f"{motion.name}: no frames to retarget")
    targets = mapped_positions(motion, naming)
    if not np.all(np.isfinite(targets)):
        bad = np.flatnonzero(~np.all(np.isfinite(targets), axis=(1, 2)))
        raise ValueError(f"{motion.name}: non-finite joint positions at frame "
                         f"{int(motion.frames[bad[0]])}")
    if skeleton is None:
        sk_name = skeleton_name or Path(src.name).stem
        if naming.rest == "zero":
            skeleton = canonical_skeleton(source_rest_targets(src, naming), sk_name)
        else:
            clav = None
            if naming.clavicles is not None:
                pos, _ = source_forward_kinematics(motion)
                clav = pos[:, [src.index(c) for c in naming.clavicles]]
            skeleton = canonical_skeleton(targets, sk_name, clav)
    poses, root = fit_poses(skeleton, targets)
    canon = Motion(skeleton, poses, root, motion.fps, motion.name)
    return Retargeted(canon, motion.times(), targets, naming)

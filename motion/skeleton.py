"""The canonical 17-joint skeleton, the 51-D pose, forward kinematics and the Motion record.

Every source skeleton (CMU BVH/ASF, Bandai Namco BVH, the procedural body) is mapped onto
this one skeleton, so that all later stages speak one pose language (DESIGN.md, "Poses").

Conventions
-----------
- World: metres, z up, floor at z = 0.
- Rest pose: standing upright, legs down, spine, neck and head up, arms hanging down,
  facing +x, the subject's left towards +y (x forward, y left, z up). Every source (mocap
  and procedural) shares this rest pose, so a 51-D pose means the same whatever the source;
  only bone lengths and the shapes of the hip and shoulder triangles differ by subject. A skeleton's ``offsets[j]`` is joint j's position relative to its parent in the rest
  pose, expressed in the parent's frame (which, at rest, is aligned with the world).
- Pose: 17 joints x 3 DOF = 51 values, the rotation vector (axis * angle, radians) of each
  joint's local rotation relative to its parent; joint 0 (pelvis) holds the global orientation.
  The root translation is kept apart (``Motion.root``).
- Heading-free pose: the pelvis yaw about world z removed (``remove_heading``), as the GPDM
  learns it (the studio places subjects facing one way).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

JOINTS: tuple[str, ...] = (
    "pelvis",
    "lhip", "lknee", "lankle",
    "rhip", "rknee", "rankle",
    "spine", "thorax", "neck", "head",
    "lshoulder", "lelbow", "lwrist",
    "rshoulder", "relbow", "rwrist",
)
PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 9, 8, 11, 12, 8, 14, 15)
N_JOINTS = len(JOINTS)
POSE_DIM = 3 * N_JOINTS
JOINT_INDEX = {name: i for i, name in enumerate(JOINTS)}
# bones as (parent, child) pairs, the body model's capsules and the skeleton drawn in rerun
BONES: tuple[tuple[int, int], ...] = tuple((p, c) for c, p in enumerate(PARENTS) if p >= 0)


@dataclass(frozen=True)
class Skeleton:
    """A subject's canonical skeleton: rest offsets of the 17 joints (metres).

    Parameters
    ----------
    offsets : (17, 3) array
        Rest-pose offset of each joint from its parent, in the parent's frame; row 0 is the
        pelvis position relative to the root translation (normally zero).
    name : str
        Subject or source name, for messages.
    """

    offsets: np.ndarray
    name: str = "subject"

    def __post_init__(self) -> None:
        off = np.asarray(self.offsets, dtype=np.float64)
        if off.shape != (N_JOINTS, 3) or not np.all(np.isfinite(off)):
            raise ValueError(f"skeleton {self.name!r}: offsets must be finite (17, 3), got {off.shape}")
        object.__setattr__(self, "offsets", off)

    def bone_lengths(self) -> np.ndarray:
        """(17,) length of the bone ending at each joint (0 for the pelvis)."""
        return np.linalg.norm(self.offsets, axis=1)

    def rest_positions(self) -> np.ndarray:
        """(17, 3) joint positions of the rest pose with the pelvis at the origin."""
        return forward_kinematics(self, np.zeros(POSE_DIM))

    def height(self) -> float:
        """Standing height from the lowest ankle to the head joint (metres)."""
        rest = self.rest_positions()
        return float(rest[:, 2].max() - rest[:, 2].min())


def pose_matrices(poses: np.ndarray) -> np.ndarray:
    """(..., 51) rotation vectors -> (..., 17, 3, 3) local rotation matrices."""
    poses = np.asarray(poses, dtype=np.float64)
    lead = poses.shape[:-1]
    mats = Rotation.from_rotvec(poses.reshape(-1, 3)).as_matrix()
    return mats.reshape(*lead, N_JOINTS, 3, 3)


def global_rotations(poses: np.ndarray) -> np.ndarray:
    """(..., 51) poses -> (..., 17, 3, 3) global rotation of every joint's frame."""
    local = pose_matrices(poses)
    glob = np.empty_like(local)
    for j, p in enumerate(PARENTS):  # 17 joints; vectorized over all leading dims
        glob[..., j, :, :] = local[..., j, :, :] if p < 0 else glob[..., p, :, :] @ local[..., j, :, :]
    return glob


def forward_kinematics(
    skeleton: Skeleton, poses: np.ndarray, root: np.ndarray | None = None
) -> np.ndarray:
    """Joint positions of poses on a skeleton.

    Parameters
    ----------
    skeleton : Skeleton
    poses : (..., 51) array of local rotation vectors.
    root : (..., 3) array, optional
        World position of the root; zero (pelvis-relative positions) when omitted.

    Returns
    -------
    (..., 17, 3) joint positions in metres.
    """
    poses = np.asarray(poses, dtype=np.float64)
    glob = global_rotations(poses)
    pos = np.empty(poses.shape[:-1] + (N_JOINTS, 3))
    off = skeleton.offsets
    for j, p in enumerate(PARENTS):
        if p < 0:
            pos[..., j, :] = off[j]
        else:
            pos[..., j, :] = pos[..., p, :] + glob[..., p, :, :] @ off[j]
    if root is not None:
        pos = pos + np.asarray(root, dtype=np.float64)[..., None, :]
    return pos


def heading(poses: np.ndarray) -> np.ndarray:
    """(...,) yaw (radians, about world z) of the pelvis forward axis (+x of its frame)."""
    r0 = Rotation.from_rotvec(np.asarray(poses, dtype=np.float64)[..., :3].reshape(-1, 3))
    fwd = r0.apply(np.array([1.0, 0.0, 0.0]))
    return np.arctan2(fwd[:, 1], fwd[:, 0]).reshape(np.shape(poses)[:-1])


def remove_heading(poses: np.ndarray, yaw: np.ndarray | float | None = None) -> np.ndarray:
    """Rotate the pelvis about world z so that its heading is zero (or minus ``yaw``).

    Parameters
    ----------
    poses : (..., 51)
    yaw : optional (...,) or scalar
        The yaw to remove; by default each pose's own heading (fully heading-free poses).
    """
    poses = np.array(poses, dtype=np.float64, copy=True)
    lead = poses.shape[:-1]
    yaw = heading(poses) if yaw is None else np.broadcast_to(np.asarray(yaw, float), lead)
    unyaw = Rotation.from_euler("z", -np.reshape(yaw, (-1, 1)))
    r0 = Rotation.from_rotvec(poses[..., :3].reshape(-1, 3))
    poses[..., :3] = (unyaw * r0).as_rotvec().reshape(*lead, 3)
    return poses


@dataclass
class Motion:
    """A mocap clip on the canonical skeleton.

    Attributes
    ----------
    skeleton : Skeleton
    poses : (T, 51) local rotation vectors
    root : (T, 3) world root (pelvis) translation, metres, z up
    fps : float
    name : str
    labels : list of str or None
        Per-frame action labels, when known.
    """

    skeleton: Skeleton
    poses: np.ndarray
    root: np.ndarray
    fps: float
    name: str = "motion"
    labels: list[str] | None = field(default=None)

    def __post_init__(self) -> None:
        self.poses = np.asarray(self.poses, dtype=np.float64)
        self.root = np.asarray(self.root, dtype=np.float64)
        t = len(self.poses)
        if self.poses.shape != (t, POSE_DIM) or self.root.shape != (t, 3):
            raise ValueError(
                f"motion {self.name!r}: poses must be (T, 51) and root (T, 3), "
                f"got {self.poses.shape} and {self.root.shape}"
            )
        if self.labels is not None and len(self.labels) != t:
            raise ValueError(f"motion {self.name!r}: {len(self.labels)} labels for {t} frames")

    def __len__(self) -> int:
        return len(self.poses)

    def positions(self, with_root: bool = True) -> np.ndarray:
        """(T, 17, 3) world joint positions (pelvis-relative when ``with_root`` is False)."""
        return forward_kinematics(self.skeleton, self.poses, self.root if with_root else None)

    def to_dict(self) -> dict[str, Any]:
        """Arrays and plain values: the skeleton (``offsets``, ``skeleton_name``), ``poses``,
        ``root``, ``fps``, ``name`` and ``labels`` (a list, or None)."""
        return {
            "offsets": self.skeleton.offsets,
            "skeleton_name": self.skeleton.name,
            "poses": self.poses,
            "root": self.root,
            "fps": self.fps,
            "name": self.name,
            "labels": None if self.labels is None else list(self.labels),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Motion:
        """The Motion of ``to_dict``; KeyError / ValueError for a malformed dict."""
        labels = d["labels"]
        return cls(
            Skeleton(np.asarray(d["offsets"]), str(d["skeleton_name"])),
            d["poses"], d["root"], float(d["fps"]), str(d["name"]),
            None if labels is None else [str(s) for s in labels],
        )

    def slice(self, start: int, stop: int) -> Motion:
        """Frames [start, stop) as a new Motion."""
        labels = None if self.labels is None else list(self.labels[start:stop])
        return Motion(self.skeleton, self.poses[start:stop], self.root[start:stop], self.fps,
                      self.name, labels)

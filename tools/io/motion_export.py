"""Tracked motion out, in world coordinates: BVH, CSV and JSON (``hulltrack export``).

Every format carries the 17 joints of motion/skeleton.py in its order, ``JOINTS``:

    pelvis, lhip, lknee, lankle, rhip, rknee, rankle, spine, thorax, neck, head,
    lshoulder, lelbow, lwrist, rshoulder, relbow, rwrist

and ``H36M_FROM_JOINTS`` maps them to the Human3.6M 17-joint order ``H36M_JOINTS`` (the
Human3.6M joint k is our joint ``H36M_FROM_JOINTS[k]``; "neck" stands for Human3.6M's
"Neck/Nose").

- **BVH**: the skeleton as a HIERARCHY rooted at the pelvis (6 channels: Xposition Yposition
  Zposition Zrotation Xrotation Yrotation; the other joints 3 rotation channels, intrinsic
  Z-X-Y Euler degrees, R = Rz Rx Ry), centimetres, **Y up** as BVH readers expect (the world's
  x forward, y left, z up become BVH z, x, y: motion/retarget.py ``Y_UP_TO_WORLD``);
  ``Frame Time`` is 1 / fps. The rest pose stands upright facing +z. Leaves (ankles, head,
  wrists) end in an End Site continuing their bone by a quarter of its length.
- **CSV**: one row per frame: ``frame``, ``time_s``, ``root_x..z`` (m), ``heading_rad``, then
  ``<joint>_x, _y, _z`` world positions in metres, z up.
- **JSON**: one object: units, up axis, fps, the joint names and parents, the Human3.6M
  mapping, the skeleton's offsets, and per frame the root, heading, local joint rotations
  (rotation vectors, heading included at the pelvis) and world joint positions.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from hulltrack.motion.retarget import Y_UP_TO_WORLD
from hulltrack.motion.skeleton import JOINTS, PARENTS, pose_matrices
from hulltrack.tools.io.atomic import write_text
from hulltrack.tools.io.jsonio import write_json
from hulltrack.tools.io.track_file import WorldTrack

__all__ = ["EXPORT_FORMATS", "H36M_FROM_JOINTS", "H36M_JOINTS", "export_motion", "write_bvh",
           "write_csv", "write_json_motion"]

EXPORT_FORMATS = ("bvh", "csv", "json")
H36M_JOINTS = ("Hip", "RHip", "RKnee", "RFoot", "LHip", "LKnee", "LFoot", "Spine", "Thorax",
               "Neck/Nose", "Head", "LShoulder", "LElbow", "LWrist", "RShoulder", "RElbow",
               "RWrist")
H36M_FROM_JOINTS = tuple(JOINTS.index(j) for j in (
    "pelvis", "rhip", "rknee", "rankle", "lhip", "lknee", "lankle", "spine", "thorax", "neck",
    "head", "lshoulder", "lelbow", "lwrist", "rshoulder", "relbow", "rwrist"))

_TO_BVH = Y_UP_TO_WORLD.T  # world (z up) -> BVH (y up): bvh = _TO_BVH @ world
_CM = 100.0


def _bvh_name(j: int) -> str:
    return JOINTS[j]


def write_bvh(path: str | Path, world: WorldTrack, poses: np.ndarray) -> Path:
    """The motion as a BVH file (module docstring); ``poses`` (T, 51) heading-free."""
    poses = np.asarray(poses, dtype=np.float64)
    T = len(poses)
    offsets = world.skeleton.offsets @ _TO_BVH.T * _CM
    children = {j: [c for c, p in enumerate(PARENTS) if p == j] for j in range(len(JOINTS))}
    out = io.StringIO()
    out.write("HIERARCHY\n")
    order: list[int] = []

    def joint(j: int, depth: int) -> None:
        pad = "  " * depth
        order.append(j)
        kind = "ROOT" if PARENTS[j] < 0 else "JOINT"
        out.write(f"{pad}{kind} {_bvh_name(j)}\n{pad}{{\n")
        out.write(f"{pad}  OFFSET {' '.join(f'{v:.6f}' for v in offsets[j])}\n")
        chans = ("Xposition Yposition Zposition " if PARENTS[j] < 0 else "") + \
            "Zrotation Xrotation Yrotation"
        out.write(f"{pad}  CHANNELS {6 if PARENTS[j] < 0 else 3} {chans}\n")
        for c in children[j]:
            joint(c, depth + 1)
        if not children[j]:
            tip = 0.25 * offsets[j]
            out.write(f"{pad}  End Site\n{pad}  {{\n{pad}    OFFSET "
                      f"{' '.join(f'{v:.6f}' for v in tip)}\n{pad}  }}\n")
        out.write(f"{pad}}}\n")

    joint(0, 0)
    # local rotations in BVH axes: R' = C R C^T; intrinsic ZXY Euler angles (R = Rz Rx Ry)
    local = pose_matrices(world.world_poses(poses))  # (T, 17, 3, 3)
    local_bvh = _TO_BVH @ local @ _TO_BVH.T
    euler = Rotation.from_matrix(local_bvh.reshape(-1, 3, 3)).as_euler("ZXY", degrees=True)
    euler = euler.reshape(T, len(JOINTS), 3)
    root = (world.root + world.skeleton.offsets[0]) @ _TO_BVH.T * _CM
    cols = [root] + [euler[:, j] for j in order]
    values = np.concatenate(cols, axis=1)
    out.write(f"MOTION\nFrames: {T}\nFrame Time: {1.0 / world.fps:.8f}\n")
    for row in values:
        out.write(" ".join(f"{v:.6f}" for v in row) + "\n")
    return write_text(Path(path), out.getvalue())


def _positions(world: WorldTrack, poses: np.ndarray) -> np.ndarray:
    return world.positions(np.asarray(poses, dtype=np.float64))


def write_csv(path: str | Path, world: WorldTrack, poses: np.ndarray) -> Path:
    """One row per frame: frame, time, root, heading, world joint positions (metres, z up)."""
    pos = _positions(world, poses)
    T = len(pos)
    header = ["frame", "time_s", "root_x", "root_y", "root_z", "heading_rad"] + \
        [f"{j}_{a}" for j in world.joint_names for a in "xyz"]
    data = np.column_stack([np.arange(T), np.arange(T) / world.fps, world.root, world.heading,
                            pos.reshape(T, -1)])
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    np.savetxt(buf, data, delimiter=",", fmt=["%d"] + ["%.6f"] * (data.shape[1] - 1))
    return write_text(Path(path), buf.getvalue())


def write_json_motion(path: str | Path, world: WorldTrack, poses: np.ndarray,
                      meta: dict | None = None) -> Path:
    """The motion as one JSON object (module docstring)."""
    world_poses = world.world_poses(np.asarray(poses, dtype=np.float64))
    doc = {
        "format": "hulltrack-motion", "version": 1, "units": "m", "up": "+z",
        "fps": world.fps, "frames": len(world_poses), "joint_names": list(world.joint_names),
        "parents": list(PARENTS),
        "h36m": {"joint_names": list(H36M_JOINTS), "from_joints": list(H36M_FROM_JOINTS)},
        "skeleton": {"offsets": world.skeleton.offsets, "name": world.skeleton.name,
                     "source": world.skeleton_source},
        "root_source": world.root_source,
        "heading_note": "yaw of the pelvis about +z, radians; zeros until the tracker "
                        "estimates the heading",
        "root": world.root, "heading": world.heading,
        "rotations": world_poses.reshape(len(world_poses), -1, 3),
        "positions": world.positions(poses),
        **({"meta": meta} if meta else {}),
    }
    return write_json(Path(path), doc)


def export_motion(fmt: str, path: str | Path, world: WorldTrack, poses: np.ndarray,
                  meta: dict | None = None) -> Path:
    """Write the motion in ``fmt`` (one of ``EXPORT_FORMATS``) to ``path``."""
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"unknown export format {fmt!r}; one of {EXPORT_FORMATS}")
    if len(poses) != len(world.root):
        raise ValueError(f"{path}: {len(poses)} poses for {len(world.root)} root positions")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    if fmt == "bvh":
        return write_bvh(path, world, poses)
    if fmt == "csv":
        return write_csv(path, world, poses)
    return write_json_motion(path, world, poses, meta)

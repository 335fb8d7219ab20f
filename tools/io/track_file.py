"""The track file: a ``TrackResult`` as one uncompressed .npz, and the tracked motion in the
world (``WorldTrack``, issue 12 §4) when the pipeline wrote it.

Entries: ``format_version`` (2 with the world entries, 1 without), ``method``, ``seed``, ``model_names``, ``actions``,
``selected_action`` (string arrays), the arrays of ``TrackResult`` by their field names,
``config`` (the TrackerConfig as JSON text) and ``has_particles``; ``particles``,
``particle_model`` and ``particle_logc`` only when kept. This is the format the tracker wrote
before the I/O layer existed, so older tracks load unchanged.

The world entries (all present, or none: a version-1 track has none): ``world_root`` (T, 3)
the pelvis position, metres, z up; ``world_heading`` (T,) the pelvis yaw about +z, radians;
``world_offsets`` (17, 3) and ``world_skeleton_name``, the subject's skeleton;
``world_skeleton_source`` ("mocap", "hull height" or "given"); ``world_root_source``;
``world_fps``; ``world_joint_names`` (the 17 joints of ``TrackResult.poses``, in order). The file is written atomically
(``tools.io.atomic``: a unique temp name, removed on failure). The sidecar .json of a
pipeline track (capture, bank) is the pipeline's, not this module's.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hulltrack.motion.skeleton import JOINTS, Skeleton, forward_kinematics, remove_heading
from hulltrack.tools.io.atomic import save_npz
from hulltrack.tools.io.errors import UserError
from hulltrack.tools.io.jsonio import to_jsonable
from hulltrack.tracker.result import TrackResult

__all__ = ["TRACK_FORMAT_VERSION", "TrackFormatError", "WorldTrack", "load_track", "load_world",
           "save_track"]

TRACK_FORMAT_VERSION = 2
_READS = (1, 2)  # version 2 only adds the optional world entries

_STRINGS = ("model_names", "actions", "selected_action")
_ARRAYS = ("poses", "latent_mean", "selected", "counts", "log_scores", "score_share",
           "respread", "observed", "switched")
_PARTICLES = ("particles", "particle_model", "particle_logc")


class TrackFormatError(UserError):
    """A file that cannot be read as a hulltrack track."""


@dataclass
class WorldTrack:
    """The tracked motion in the world frame, beside a TrackResult's joint rotations.

    Attributes
    ----------
    root : (T, 3) world position of the pelvis (metres, z up): x, y from the hull's centroid,
        z the pose's pelvis height above the floor (tools/world_motion.py)
    heading : (T,) the pelvis yaw about world +z (radians, 0 = facing +x). The tracker's poses
        are heading-free; until it estimates the heading (issue 12 §3) this is zeros
    skeleton : the subject's skeleton (bone lengths)
    skeleton_source : "mocap" (the capture's), "hull height" (a body of the hull's standing
        height) or "given" (a height passed in)
    fps : frames per second
    joint_names : the joints of the poses, in order (motion/skeleton.py JOINTS)
    root_source : how ``root`` was found
    """

    root: np.ndarray
    heading: np.ndarray
    skeleton: Skeleton
    skeleton_source: str
    fps: float
    joint_names: tuple[str, ...] = JOINTS
    root_source: str = "hull centroid (x, y), pose pelvis height (z)"

    def __post_init__(self) -> None:
        self.root = np.asarray(self.root, dtype=np.float64).reshape(-1, 3)
        self.heading = np.asarray(self.heading, dtype=np.float64).reshape(-1)
        self.joint_names = tuple(str(j) for j in self.joint_names)
        if len(self.heading) != len(self.root):
            raise ValueError(f"world track: {len(self.root)} root positions, "
                             f"{len(self.heading)} headings")
        if not self.fps > 0:
            raise ValueError(f"world track: fps must be > 0, got {self.fps}")

    def world_poses(self, poses: np.ndarray) -> np.ndarray:
        """(T, 51) the heading-free ``poses`` turned by ``heading`` (pelvis yaw added)."""
        return remove_heading(poses, yaw=-self.heading)

    def positions(self, poses: np.ndarray) -> np.ndarray:
        """(T, 17, 3) world joint positions of ``poses`` (metres, z up)."""
        return forward_kinematics(self.skeleton, self.world_poses(poses), self.root)


def _world_arrays(world: WorldTrack) -> dict:
    return {"world_root": world.root, "world_heading": world.heading,
            "world_offsets": world.skeleton.offsets,
            "world_skeleton_name": np.array(world.skeleton.name),
            "world_skeleton_source": np.array(world.skeleton_source),
            "world_root_source": np.array(world.root_source),
            "world_fps": np.array(float(world.fps)),
            "world_joint_names": np.array(world.joint_names, dtype=str)}


def save_track(result: TrackResult, path: str | Path, world: WorldTrack | None = None) -> Path:
    """Write ``result`` (and its ``world`` motion) to ``path`` (.npz) atomically; returns
    ``path``. The folder must exist."""
    if world is not None and len(world.root) != result.n_frames:
        raise ValueError(f"{path}: the world track has {len(world.root)} frames, the track "
                         f"{result.n_frames}")
    d = result.to_dict()
    arrays = {
        # a track without world entries stays a version-1 file, which older readers take
        "format_version": np.array(TRACK_FORMAT_VERSION if world is not None else 1),
        "method": np.array(d["method"]), "seed": np.array(d["seed"]),
        **{k: np.array(d[k], dtype=str) for k in _STRINGS},
        **{k: d[k] for k in _ARRAYS},
        "config": np.array(json.dumps(to_jsonable(d["config"]))),
        "has_particles": np.array(result.has_particles),
    }
    if result.has_particles:
        arrays.update({k: d[k] for k in _PARTICLES})
    if result.heading is not None:  # the tracked heading (degrees), optional: older readers skip it
        arrays["heading"] = np.asarray(result.heading, dtype=np.float64)
    if world is not None:
        arrays.update(_world_arrays(world))
    return save_npz(path, compressed=False, **arrays)


def load_track(path: str | Path) -> TrackResult:
    """Read a track written by ``save_track`` (or by the tracker before it).

    Raises
    ------
    TrackFormatError
        Unreadable file, missing entries or another format version (the message names the file).
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            version = int(z["format_version"])
            if version not in _READS:
                raise TrackFormatError(f"{path}: track format version {version}, this hulltrack "
                                       f"reads {list(_READS)}")
            names = ("method", "seed", *_STRINGS, *_ARRAYS)
            if bool(z["has_particles"]):
                names += _PARTICLES
            d = {k: z[k] for k in names}
            if "heading" in z.files:
                d["heading"] = z["heading"]
            d["config"] = json.loads(str(z["config"]))
        return TrackResult.from_dict(d)
    except TrackFormatError:
        raise
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        # json.JSONDecodeError is a ValueError
        raise TrackFormatError(f"{path}: not a hulltrack track file ({exc})") from exc


def load_world(path: str | Path) -> WorldTrack | None:
    """The world motion of a track file, None for a track without it (format version 1)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            if "world_root" not in z.files:
                return None
            return WorldTrack(z["world_root"], z["world_heading"],
                              Skeleton(z["world_offsets"], str(z["world_skeleton_name"])),
                              str(z["world_skeleton_source"]), float(z["world_fps"]),
                              tuple(z["world_joint_names"].tolist()),
                              str(z["world_root_source"]))
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise TrackFormatError(f"{path}: not a hulltrack track file ({exc})") from exc

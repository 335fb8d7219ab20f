"""The motion file: a ``Motion`` (motion/skeleton.py) as one uncompressed ``.npz``.

Arrays: ``offsets`` (17, 3) and ``skeleton_name`` (the skeleton), ``poses`` (T, 51), ``root``
(T, 3), ``positions`` (T, 17, 3) world joint positions (written for other tools to read;
the reader recomputes them from the poses), ``fps``, ``name``, ``labels`` (T,) str and
``has_labels`` (False: the motion has no labels, ``labels`` is empty). Written atomically.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hulltrack.motion.skeleton import Motion
from hulltrack.tools.io.atomic import save_npz
from hulltrack.tools.io.errors import UserError

__all__ = ["load_motion", "save_motion"]


def save_motion(motion: Motion, path: str | Path) -> Path:
    """Write ``motion`` to ``path`` (.npz) atomically; returns ``path``."""
    d = motion.to_dict()
    return save_npz(
        path,
        compressed=False,
        offsets=d["offsets"],
        skeleton_name=np.array(d["skeleton_name"]),
        poses=d["poses"],
        root=d["root"],
        positions=motion.positions(),
        fps=np.array(d["fps"]),
        name=np.array(d["name"]),
        labels=np.array(d["labels"] if d["labels"] is not None else [], dtype=str),
        has_labels=np.array(d["labels"] is not None),
    )


def load_motion(path: str | Path) -> Motion:
    """Read a Motion written by ``save_motion``; UserError naming the file for another file."""
    path = Path(path)
    try:
        with np.load(path) as z:
            return Motion.from_dict({
                "offsets": z["offsets"],
                "skeleton_name": str(z["skeleton_name"]),
                "poses": z["poses"],
                "root": z["root"],
                "fps": float(z["fps"]),
                "name": str(z["name"]),
                "labels": list(z["labels"]) if bool(z["has_labels"]) else None,
            })
    except (OSError, KeyError, ValueError) as exc:
        raise UserError(f"{path}: not a hulltrack motion file ({exc})") from exc

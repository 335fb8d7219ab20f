"""Tiny banks for tests: procedural gaits with a cheap stand-in feature (a fixed random
linear map of the root-centred, heading-free joint positions plus noise), few iterations.

Shared by tests/motion/test_bank.py (training, portals) and tests/tools/test_bank_file.py
(the folder format).
"""

from __future__ import annotations

import numpy as np

from hulltrack.motion.bank import ActionData
from hulltrack.motion.gpdm import GPDMConfig
from hulltrack.motion.paths import pose_frame_positions
from hulltrack.motion.procedural import procedural_motion

N_FRAMES = 50
DIM = 24
NAMES = ("walk", "fast_walk", "jog")
CONFIG = GPDMConfig(max_iter=8, num_threads=1)
_PROJ = np.random.default_rng(7).standard_normal((51, DIM))


def feature(pos: np.ndarray) -> np.ndarray:
    return pos.reshape(len(pos), -1) @ _PROJ


def make_action(name: str, seed: int, clips=None) -> ActionData:
    m = procedural_motion(name, N_FRAMES, seed=seed)
    noise = 0.01 * np.random.default_rng(100 + seed).standard_normal((N_FRAMES, DIM))
    return ActionData(name, m, feature(pose_frame_positions(m)) + noise, clip_lengths=clips)


def make_actions() -> list[ActionData]:
    """The three actions, walk in two clips (each clip its own GPDM sequence)."""
    return [make_action(n, k, clips=(30, 20) if n == "walk" else None)
            for k, n in enumerate(NAMES)]


def path_features(a: ActionData, b: ActionData, path) -> np.ndarray:
    """Stand-in of the voxel interpolation: the same map of the path's joint positions, with
    the end rows the end frames' own features."""
    f = feature(path.positions)
    f[0], f[-1] = a.features[path.i], b.features[path.j]
    return f

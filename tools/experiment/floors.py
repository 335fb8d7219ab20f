"""The error budget's floors on one test sequence (issue 11 section 1), and which frames count.

The figures themselves are ``tracker.budget``'s; here they are taken per sequence:

- ``nearest_pose_mm``: the representation floor, the nearest training pose of any action;
- ``model_floor_mm``: the model floor, the best pose any model of the independent bank
  expresses per frame;
- ``scored_frames``: the frames with a model (the no-model rule of ``sets.toml``): the others
  are NaN in every figure of the sequence, and left out of its RMS and selection.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hulltrack.motion.bank import ModelBank
from hulltrack.motion.skeleton import Motion
from hulltrack.tracker.budget import model_floor_mm as _model_floor
from hulltrack.tracker.budget import representation_floor_mm

__all__ = ["model_floor_mm", "nearest_pose_mm", "scored_frames"]


def scored_frames(labels: Sequence[str], actions: Sequence[str]) -> np.ndarray:
    """(T,) bool: the frames whose true action is one of ``actions`` (has a model)."""
    return np.isin(np.asarray(list(labels), dtype=object), list(actions))


def nearest_pose_mm(train_poses: np.ndarray, test: Motion,
                    scored: np.ndarray | None = None) -> np.ndarray:
    """(T,) per-frame RMS joint error (mm) of the training pose nearest to each test frame.

    A reference, not a method: the error left if the tracker picked, at every frame, the best
    of the training poses (any action), on the test subject's skeleton, root-relative and
    heading-free (``tracker.budget.representation_floor_mm``). ``scored``: NaN elsewhere.
    """
    out = representation_floor_mm(np.asarray(train_poses), test.skeleton, test.poses)
    return out if scored is None else np.where(scored, out, np.nan)


def model_floor_mm(bank: ModelBank, test: Motion, labels: Sequence[str]) -> np.ndarray:
    """(T,) per-frame model floor (mm): the pose the independent ``bank`` can express nearest
    to the truth, the best over its models of ``tracker.budget.model_floor_mm`` (its
    defaults); NaN where the frame's action has no model (those frames are not scored).

    Over all models, not only the labelled action's: the filter may express a frame with any
    model, and on a crossfaded transition the label changes before the motion does, so the
    labelled model's floor is no floor there (the demo: 21.4 mm for the labelled model, 5.9 mm
    over both, M5 itself 16.9 mm).
    """
    if bank.kind != "independent":
        raise ValueError(f"the model floor needs an independent bank, not {bank.kind!r}")
    labels = np.asarray(list(labels), dtype=object)
    if len(labels) != len(test):
        raise ValueError(f"{len(labels)} labels for the {len(test)} frames of {test.name!r}")
    names = [m.name for m in bank.models]
    out = np.min([_model_floor(m.gpdm, test.skeleton, test.poses)[0] for m in bank.models],
                 axis=0)
    out[~np.isin(labels, names)] = np.nan
    return out

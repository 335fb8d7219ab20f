"""The error budget's floors on one test sequence (issue 11 section 1), and which frames count.

The figures themselves are ``tracker.budget``'s; here they are taken per sequence:

- ``nearest_pose_mm``: the representation floor, the nearest training pose of any action;
- ``model_floor_mm``: the model floor, the best pose any model of the independent bank
  expresses per frame;
- ``feature_optimum_mm``: the feature optimum, per frame the pose at the latent point of any
  model that Eq. 1 scores highest on the frame's own feature (no dynamics, no particles);

each with the action it names per frame, the selection half of the budget: the action of
the nearest training pose says what the poses alone can tell apart, the model floor's what
the bank can express, the feature optimum's what one frame's features tell;
- ``scored_frames``: the frames with a model (the no-model rule of ``sets.toml``): the others
  are NaN in every figure of the sequence, and left out of its RMS and selection.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hulltrack.motion.bank import ModelBank
from hulltrack.motion.skeleton import Motion
from hulltrack.tracker.budget import (
    bank_model_floor_mm,
    feature_optimum,
    representation_floor_mm,
)
from hulltrack.tracker.config import TrackerConfig

__all__ = ["feature_optimum_mm", "model_floor_mm", "nearest_pose_mm", "scored_frames"]


def scored_frames(labels: Sequence[str], actions: Sequence[str]) -> np.ndarray:
    """(T,) bool: the frames whose true action is one of ``actions`` (has a model)."""
    return np.isin(np.asarray(list(labels), dtype=object), list(actions))


def nearest_pose_mm(train_poses: np.ndarray, train_labels: Sequence[str], test: Motion,
                    scored: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(T,) per-frame RMS joint error (mm) of the training pose nearest to each test frame,
    and (T,) that pose's action (``train_labels``, one per training pose).

    A reference, not a method: the error left if the tracker picked, at every frame, the best
    of the training poses (any action), on the test subject's skeleton, root-relative and
    heading-free (``tracker.budget.representation_floor_mm``). ``scored``: NaN elsewhere.
    """
    train_labels = np.asarray(list(train_labels), dtype=object)
    if len(train_labels) != len(train_poses):
        raise ValueError(f"{len(train_labels)} labels for {len(train_poses)} training poses")
    out, j = representation_floor_mm(np.asarray(train_poses), test.skeleton, test.poses)
    return (out if scored is None else np.where(scored, out, np.nan)), train_labels[j]


def model_floor_mm(bank: ModelBank, test: Motion, labels: Sequence[str]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(T,) per-frame model floor (mm): the pose the independent ``bank`` can express nearest
    to the truth, the best over its models of ``tracker.budget.model_floor_mm`` (its
    defaults); NaN where the frame's action has no model (those frames are not scored). And
    (T,) the action of that pose: the label of its model's training sample nearest to the
    latent found (``ModelBank.pose_labels``, as the filter names its estimate by default).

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
    out, action, _ = bank_model_floor_mm(bank, test.skeleton, test.poses)
    out[~np.isin(labels, names)] = np.nan
    return out, action


def feature_optimum_mm(bank: ModelBank, features_raw: np.ndarray, test: Motion,
                       labels: Sequence[str], config: TrackerConfig | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(T,) per-frame RMS (mm) of the feature optimum (``tracker.budget.feature_optimum``):
    the pose the bank's models express at the latent point Eq. 1 likes best for each frame's
    raw feature ``features_raw`` (T, F), without dynamics; between the model floor and this
    figure lies what the features cannot tell apart, between it and the oracle track what the
    filter adds or loses. NaN where the frame's action has no model, or without evidence.
    And (T,) the action the optimum names ("" without evidence). ``config``: the filter's
    settings (Eq. 1's weights; None: the defaults)."""
    from hulltrack.tracker.metrics import pose_error

    labels = np.asarray(list(labels), dtype=object)
    if len(labels) != len(test) or len(features_raw) != len(test):
        raise ValueError(f"{len(labels)} labels and {len(features_raw)} features for the "
                         f"{len(test)} frames of {test.name!r}")
    poses, model, action = feature_optimum(bank, bank.normalize(np.asarray(features_raw)),
                                           config=config)
    ok = model >= 0
    out = np.full(len(test), np.nan)
    if ok.any():
        out[ok] = pose_error(test.skeleton, poses[ok], test.poses[ok]).per_frame_mm
    out[~np.isin(labels, [m.name for m in bank.models])] = np.nan
    return out, action

"""The bank's training data from captures: actions as ``ActionData``, and the path features.

The bank (motion/bank.py) learns from arrays: per action a Motion and raw per-frame features,
and a ``PathFeatureFn`` that gives the features of a synthesized transition path (Sec. 5.2).
This module adapts the captures' hulls, silhouette contours and cameras to that: the per-action
inputs a path needs live here, in ``TrainingAction``, looked up by action name, and never
travel inside the bank's records.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from hulltrack.descriptors import path_features as pf
from hulltrack.descriptors.volume import DEFAULT_VOLUME_NORM, SCALE_RULES, norm_kwargs
from hulltrack.motion.bank import ActionData
from hulltrack.motion.paths import world_path_joints
from hulltrack.motion.skeleton import BONES, Motion
from hulltrack.recon.camera import Camera
from hulltrack.tools.io.errors import UserError
from hulltrack.tools.io.features import FeatureSet
from hulltrack.tools.io.hulls import HullSet

__all__ = ["PathObserver", "TrainingAction", "action_data", "join_clips", "path_feature_fn"]

PathObserver = Callable[[str, str, int, int, list], None]
"""(source, target, i, j, the interpolated surface voxels of each row) of a volume path, for
a recording; it sees the path's rows and changes nothing."""


@dataclass
class TrainingAction:
    """One action's training material, its clips joined in order.

    Attributes
    ----------
    name : the action
    motion : its mocap (the clips concatenated)
    features : its raw per-frame features (before any bank-specific step)
    hulls : its hulls (for the volume paths' interpolation)
    camera : the shape contexts' view (for the 2-D paths); the first camera for volume
    clip_lengths : frames of each clip (each its own GPDM sequence)
    scales : (T, 3) per frame, the subject scale of its clip's capture (``FeatureSet.scale``)
        for subject-normalized volume paths; None for metric descriptors
    """

    name: str
    motion: Motion
    features: FeatureSet
    hulls: HullSet
    camera: Camera
    clip_lengths: tuple[int, ...]
    scales: np.ndarray | None = None


def join_clips(name: str, parts: Sequence[tuple[Sequence[Camera], Motion, FeatureSet, HullSet]],
               where: Sequence[str], volume_norm: str | None = None) -> TrainingAction:
    """An action's clips (cameras, motion, features, hulls per training capture) as one action.

    ``where``: each part's capture, for the messages. The clips must share one rig; their
    motions, features and hulls are concatenated in order. ``volume_norm``: a subject-normalized
    one ("stature", "subject") keeps each frame's subject scale (its capture's features'
    ``FeatureSet.scale``), for the path features; None or "metric" none.
    """
    scales = (np.concatenate([np.tile(p[2].scale, (len(p[3]), 1)) for p in parts])
              if volume_norm in SCALE_RULES else None)
    cams0, m0, fs0, h0 = parts[0]
    for (cams, *_), w in zip(parts[1:], where[1:]):
        if [c.name for c in cams] != [c.name for c in cams0]:
            raise UserError(f"{w}: cameras {[c.name for c in cams]} differ from {where[0]}'s")
    by_name = {c.name: c for c in cams0}
    camera = by_name[fs0.camera] if fs0.camera else cams0[0]
    if len(parts) == 1:
        return TrainingAction(name, m0, fs0, h0, camera, (len(m0),), scales)
    motions = [p[1] for p in parts]
    labels = [lab for m in motions for lab in (m.labels or [name] * len(m))]
    motion = Motion(m0.skeleton, np.concatenate([m.poses for m in motions]),
                    np.concatenate([m.root for m in motions]), m0.fps, name, labels)
    return TrainingAction(name, motion, FeatureSet.concatenate([p[2] for p in parts]),
                          HullSet.concatenate([p[3] for p in parts]), camera,
                          tuple(len(m) for m in motions), scales)


def action_data(action: TrainingAction, codebook=None) -> ActionData:
    """The bank's record of an action: its raw features, volume descriptors or the
    bag-of-features of its shape contexts against ``codebook``."""
    fs = action.features
    raw = fs.values if fs.kind == "volume" else fs.bof(codebook)
    return ActionData(name=action.name, motion=action.motion, features=raw,
                      clip_lengths=action.clip_lengths)


def path_feature_fn(feature: str, voxel: float, actions: Mapping[str, TrainingAction],
                    codebook=None, on_path: PathObserver | None = None):
    """The bank's PathFeatureFn for ``feature`` (Sec. 5.2), on the actions' own material.

    volume: voxel-level interpolation of the two end frames' hulls riding on the path's world
    joints, re-voxelized, then the volume descriptor of each row. shape-context: edge-point
    interpolation in the action's camera, with the joints projected into it, then the
    bag-of-features against the bank's codebook. ``actions``: the training material by action
    name (every action a path can join). ``on_path``: sees each volume path's interpolated
    surface voxels (for logging).
    """

    def volume_fn(a: ActionData, b: ActionData, path) -> np.ndarray:
        ta, tb = actions[a.name], actions[b.name]
        joints = world_path_joints(a.motion, path.i, b.motion, path.j, path.poses, path.u)
        ja, jb = a.motion.positions()[path.i], b.motion.positions()[path.j]
        surfaces = [] if on_path is not None else None
        kw = {}
        if ta.scales is not None:
            # the two end frames' subjects (one, for one training subject): the mean scale
            kw = norm_kwargs(DEFAULT_VOLUME_NORM, 0.5 * (ta.scales[path.i] + tb.scales[path.j]))
        out = pf.path_volume_descriptors(ta.hulls.body_points(path.i), ja,
                                         tb.hulls.body_points(path.j), jb, joints, voxel=voxel,
                                         bones=BONES, surfaces_out=surfaces, **kw)
        if on_path is not None:
            on_path(a.name, b.name, int(path.i), int(path.j), surfaces)
        return out

    def shape_context_fn(a: ActionData, b: ActionData, path) -> np.ndarray:
        ta, tb = actions[a.name], actions[b.name]
        cam = ta.camera
        joints = world_path_joints(a.motion, path.i, b.motion, path.j, path.poses, path.u)
        proj = cam.project(joints.reshape(-1, 3))[0].reshape(len(joints), -1, 2)
        ja = cam.project(a.motion.positions()[path.i])[0]
        jb = cam.project(b.motion.positions()[path.j])[0]
        return pf.path_shape_context_features(ta.features.contours[path.i], ja,
                                              tb.features.contours[path.j], jb, proj, codebook,
                                              bones=BONES)

    return volume_fn if feature == "volume" else shape_context_fn

"""The model bank: one GPDM per action trained with its transition paths (Sec. 4.4, L1-L3),
and the unified baselines M1 / M2 in the same format.

Kinds
-----
``independent`` (M3, M4 and M5 share it): L1-L3 of Sec. 4.4. For action i (in the given
order) and every earlier action j < i the transition paths between i and j are synthesized in
both directions (``motion.paths.transition_paths``), their features computed by the caller's
``path_feature_fn``, and model i is trained on action i's own frames plus all of those
synthesized samples. Model j is never touched again: adding action N+1 (``add_action``) runs
L2 once and leaves every other model file byte-identical.

``unified`` (M1): one GPDM of all actions' frames, each action its own sequence, no paths,
per-sample action labels.

``topological`` (M2, Urtasun et al. 2007): ``unified`` plus the pair term of ``fit_gpdm``
pulling together, in latent space, the frame pairs of different actions given by the
transition end points (``find_end_points``) of every pair of actions.

Decisions (NOTES.md "decide" points this module owns)
----------------------------------------------------
- Training rows of a path. A ``TransitionPath`` has K = n_synth + 2 rows, its first and last
  rows being the two real end frames. Model i is trained on the n_synth *synthesized* rows
  only (rows 1..K-2), each path as its own sequence (no dynamics term across its boundaries):
  the end frame in i is already a real sample of i, and the end frame in j is a real sample of
  j, so neither is duplicated. ``sample_path_index`` is the row index along the path (1..K-2).
  A path with n_synth = 0 adds no sample (only portals, below).
- Portals (NOTES.md "Diffusion and moving between models", "map the particle into n"). A
  portal is (model m, sample s) -> (model n, sample t): a particle whose nearest training
  sample in m is s may be moved to the latent point X_n[t] of n. For a path between i and j
  (model i holds its synthesized samples):
    * forward, in model i: every synthesized sample -> the path's end frame in j (a real sample
      of j, so its latent point in j is the exact correspondent of the path's end pose);
    * reverse, in model j (whose files must not change, so this lives in the manifest): j's
      end frame of the path -> the synthesized sample of the path *adjacent to* that end frame
      (the nearest path pose to it, row 1 for a path leaving j, row K-2 for one arriving in j);
    * a path with n_synth = 0 links its two real end frames in both directions.
  When one sample has several portals (a frame of j that ends paths of several later models)
  the per-sample arrays keep the first in manifest order (the earliest path); the complete
  list stays in ``ModelBank.portals``. The tracker's rule generalizes to "nearest sample has a
  portal (``portal_target_model >= 0``)".
- Feature normalization (NOTES.md Eq. 1 "decide"). One ``FeatureNormalizer`` for the bank,
  fitted on the raw features of the *real* frames of the actions given to ``build_bank``;
  synthesized features are excluded (they are interpolations of real frames and add no new
  range, and the normalizer then does not depend on the path settings). ``add_action`` keeps
  that normalizer fixed (refitting would invalidate the untouched models, trained on features
  normalized by it), so a bank built incrementally and one built at once differ slightly.
- Poses. Every model learns per-frame heading-free poses (``heading_free``), the convention
  of ``motion.paths`` whose path rows are heading-free, so a model's real and synthesized
  samples agree whatever heading the caller left in ``ActionData.motion``.
- M2 pairs and weight: the pairs are ``find_end_points`` of every pair of actions (both clips
  on the first one's skeleton, as ``transition_paths`` compares them); the weight is
  ``default_pair_weight`` (D_eff / (0.45 latent rms)^2) unless given.
- Path features. ``path_feature_fn(a, b, path)`` returns (K, F) raw features for the K rows of
  a path from action a to action b. When it is None, a crude stand-in blends the two end
  features linearly along the path (the paper interpolates surface voxels instead, Sec. 5.2).

Files (``ModelBank.save``)
--------------------------
``manifest.json`` (format version, kind, feature type, actions, normalizer, codebook, settings,
paths, portals, per-model file names, sha256 and training report), and per model
``model_<k>_<name>.gpdm`` (``GPDM.save``) and ``model_<k>_<name>.samples.npz`` (sample info).
Saving into the folder of the bank it came from rewrites only new or changed model files and
then the manifest (temp file, then rename); saving to a new folder writes a temp folder and
renames it into place.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from hulltrack.descriptors.normalize import VOLUME_GROUPS, FeatureNormalizer
from hulltrack.motion.gpdm import GPDM, GPDMConfig, fit_gpdm
from hulltrack.motion.paths import TransitionPath, find_end_points, pose_frame_positions, transition_paths
from hulltrack.motion.skeleton import POSE_DIM, Motion, remove_heading

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
KINDS = ("independent", "unified", "topological")
FEATURE_TYPES = ("volume", "shape-context")

PathFeatureFn = Callable[["ActionData", "ActionData", TransitionPath], np.ndarray]
"""(action a, action b, path from a to b) -> (K, F) RAW features of the K rows of the path;
its first and last rows are the end frames' own features."""

ProgressFactory = Callable[[str], Any]
"""label (the action name, or "unified") -> the ``progress`` callback of ``fit_gpdm`` for that
model, ``callback(iteration, max_iter, objective)`` (e.g. one tqdm bar per action), or None."""


class BankFormatError(ValueError):
    """A bank folder that cannot be read as this version / feature type of bank."""


# ---------------------------------------------------------------------------------------------
# data records


@dataclass
class ActionData:
    """One training action: its capture's canonical motion and raw per-frame features.

    Attributes
    ----------
    name : str
        Action name (unique in a bank; used in file names).
    motion : Motion
        Canonical motion of the training capture (heading already handled by the caller).
    features : (T, F) array
        RAW per-frame features (normalized by the bank).
    extra : Any
        Opaque per-frame inputs ``path_feature_fn`` needs (e.g. surface voxels); not saved.
    clip_lengths : sequence of int, optional
        Split of the T frames, in order, into clips (each its own GPDM sequence); one
        sequence when None.
    """

    name: str
    motion: Motion
    features: np.ndarray
    extra: Any = None
    clip_lengths: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"action name must be a non-empty string, got {self.name!r}")
        self.features = np.asarray(self.features, dtype=np.float64)
        t = len(self.motion)
        if self.features.ndim != 2 or len(self.features) != t:
            raise ValueError(
                f"action {self.name!r}: features must be (T, F) with T = {t} motion frames, "
                f"got {self.features.shape}"
            )
        bad = ~np.all(np.isfinite(self.features), axis=1)
        if bad.any():
            raise ValueError(
                f"action {self.name!r}: non-finite features at frame {int(np.argmax(bad))}"
            )
        if self.clip_lengths is None:
            self.clip_lengths = (t,)
        self.clip_lengths = tuple(int(n) for n in self.clip_lengths)
        if sum(self.clip_lengths) != t or min(self.clip_lengths) < 1:
            raise ValueError(
                f"action {self.name!r}: clip lengths {self.clip_lengths} must be >= 1 and sum "
                f"to its {t} frames"
            )


@dataclass
class ActionModel:
    """One GPDM of the bank and what each of its training samples is.

    Samples are the rows of ``gpdm.X`` in training order: the real frames first (sample
    index == frame index; for unified models actions in bank order), then the synthesized
    rows of each path in path order.

    Attributes
    ----------
    name : str
        The action (``"unified"`` for the single model of unified / topological banks).
    gpdm : GPDM
    sample_action : (N,) str
        Action of each sample (the model's action for its synthesized samples too).
    sample_frame : (N,) int
        Frame index in its action for real samples, -1 for synthesized ones.
    sample_is_synthetic : (N,) bool
    sample_path : (N,) int
        Bank path id (index into ``ModelBank.paths``), -1 for real samples.
    sample_path_index : (N,) int
        Row of the sample along its path (1..K-2), -1 for real samples.
    sample_other_model : (N,) int
        Index of the model at the path's other end, -1 for real samples.
    portal_target_model : (N,) int
        Model a particle nearest to this sample may move to (-1: none), from the portals.
    portal_target_latent : (N, d) float
        The latent point in that model (NaN where none).
    pairs : (P, 2) int or None
        Topological bank only: the sample pairs pulled together.
    report : dict
        Training report (objective, iterations, seconds, ...).
    """

    name: str
    gpdm: GPDM
    sample_action: np.ndarray
    sample_frame: np.ndarray
    sample_is_synthetic: np.ndarray
    sample_path: np.ndarray
    sample_path_index: np.ndarray
    sample_other_model: np.ndarray
    portal_target_model: np.ndarray = None  # type: ignore[assignment]
    portal_target_latent: np.ndarray = None  # type: ignore[assignment]
    pairs: np.ndarray | None = None
    report: dict = field(default_factory=dict)
    # the file this model was saved to / loaded from and its hashes, to skip rewriting it
    _files: dict | None = field(default=None, repr=False, compare=False)

    @property
    def n_samples(self) -> int:
        return len(self.sample_action)

    @property
    def latent(self) -> np.ndarray:
        """(N, d) latent points of the training samples."""
        return np.asarray(_to_numpy(self.gpdm.X))

    def nearest_samples(self, x: np.ndarray) -> np.ndarray:
        """(P,) index of the training sample nearest (Euclidean, latent space) to each of the
        (P, d) points ``x``: the test of Sec. 4.3 step 2 (a KD-tree, built once)."""
        tree = self.__dict__.get("_tree")
        if tree is None:
            tree = self.__dict__["_tree"] = cKDTree(self.latent)
        x = np.asarray(_to_numpy(x)).reshape(-1, self.latent.shape[1])
        return tree.query(x)[1].astype(np.int64)


@dataclass
class ModelBank:
    """A set of action models (or one unified model) with its normalization and paths.

    Attributes
    ----------
    kind : "independent" | "unified" | "topological"
    feature_type : "volume" | "shape-context"
    actions : list of str, in training order
    normalizer : FeatureNormalizer
    codebook : dict or None  (shape-context codebook, ``Codebook.to_dict()``)
    settings : dict  (GPDM config, path options, pair weight, normalizer rule)
    models : list of ActionModel  (one per action, or one for unified / topological)
    paths : list of dict
        Per synthesized path: id, from, to (action names), i (frame in from), j (frame in to),
        n_synth, model (index of the model holding its samples), other_model (the earlier
        model at its other end), samples ([start, stop) rows in model), end_in_model and
        end_in_other (its end frames in the two models' actions).
    portals : list of dict
        model, sample, target_model, target_sample, path (see the module docstring).
    format_version : int
    """

    kind: str
    feature_type: str
    actions: list[str]
    normalizer: FeatureNormalizer
    codebook: dict | None
    settings: dict
    models: list[ActionModel]
    paths: list[dict] = field(default_factory=list)
    portals: list[dict] = field(default_factory=list)
    format_version: int = FORMAT_VERSION
    # the training data in memory (not saved), so that add_action can synthesize paths
    training: list[ActionData] | None = field(default=None, repr=False, compare=False)

    def normalize(self, features_raw: np.ndarray) -> np.ndarray:
        """Raw features (..., F) -> the normalized features the models were trained on."""
        f = np.asarray(features_raw, dtype=np.float64)
        return np.asarray(self.normalizer.transform(f.reshape(-1, f.shape[-1]))).reshape(f.shape)

    def model_index(self, action: str) -> int:
        """Index of the model of ``action`` (independent) or 0 (unified / topological)."""
        if self.kind != "independent":
            if action not in self.actions:
                raise KeyError(f"action {action!r} not in bank {self.actions}")
            return 0
        return [m.name for m in self.models].index(action)

    def save(self, directory: str | Path) -> None:
        """Write the bank to ``directory`` (see the module docstring); atomic."""
        save_bank(self, directory)


# ---------------------------------------------------------------------------------------------
# building


def build_bank(
    actions: list[ActionData],
    kind: str = "independent",
    feature_type: str = "volume",
    path_feature_fn: PathFeatureFn | None = None,
    gpdm_config: GPDMConfig | None = None,
    codebook: dict | None = None,
    progress: ProgressFactory | None = None,
    *,
    path_options: dict | None = None,
    pair_weight: float | None = None,
) -> ModelBank:
    """Train a model bank (Sec. 4.4 L1-L3 for ``independent``; M1 / M2 baselines).

    Parameters
    ----------
    actions : list of ActionData, in training order (L1's order)
    kind : "independent" | "unified" | "topological"
    feature_type : "volume" | "shape-context"
    path_feature_fn : PathFeatureFn, optional
        Features of the synthesized path rows (independent only); linear blend of the end
        features when None.
    gpdm_config : GPDMConfig, optional
        Defaults to ``GPDMConfig()``; the same config trains every model.
    codebook : dict, optional
        The shape-context codebook (``Codebook.to_dict()``), stored in the manifest.
    progress : callable, optional
        ``progress(label)`` -> the ``progress`` argument of ``fit_gpdm`` for that model.
    path_options : dict, optional
        Keyword arguments of ``transition_paths`` (independent) / ``find_end_points``
        (topological), stored in the settings and reused by ``add_action``.
    pair_weight : float, optional
        Weight of the topological pair term (overrides ``gpdm_config.pair_weight``); by
        default ``default_pair_weight`` of the training poses.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown bank kind {kind!r}; expected one of {KINDS}")
    if feature_type not in FEATURE_TYPES:
        raise ValueError(f"unknown feature type {feature_type!r}; expected one of {FEATURE_TYPES}")
    if not actions:
        raise ValueError("build_bank needs at least one action")
    _check_actions(actions)
    config = gpdm_config if gpdm_config is not None else GPDMConfig()
    # Eq. 1 normalization: real frames of these actions only (module docstring)
    raw = np.concatenate([a.features for a in actions])
    groups = (
        VOLUME_GROUPS if feature_type == "volume" and raw.shape[1] == len(VOLUME_GROUPS) else None
    )
    normalizer = FeatureNormalizer().fit(raw, groups)
    settings = {
        "gpdm": _jsonable(dataclasses.asdict(config)),
        "path_options": _jsonable(dict(path_options or {})),
        "pair_weight": None,
        "normalizer_fit": "real frames of the actions given to build_bank",
        "path_features": "caller" if path_feature_fn is not None else "linear-blend",
        "path_training_rows": "synthesized rows only (1..K-2)",
    }
    bank = ModelBank(
        kind=kind,
        feature_type=feature_type,
        actions=[a.name for a in actions],
        normalizer=normalizer,
        codebook=codebook,
        settings=settings,
        models=[],
        training=list(actions),
    )
    if kind == "independent":
        for i in range(len(actions)):
            model, paths, portals = _train_action_model(
                i, actions, bank, path_feature_fn, config, progress, path_options or {}
            )
            bank.models.append(model)
            bank.paths.extend(paths)
            bank.portals.extend(portals)
    else:
        bank.models.append(
            _train_unified(
                actions,
                bank,
                config,
                progress,
                path_options or {},
                pair_weight,
                topological=(kind == "topological"),
            )
        )
    _assemble_portals(bank)
    return bank


def add_action(
    bank: ModelBank,
    action: ActionData,
    path_feature_fn: PathFeatureFn | None = None,
    *,
    previous: list[ActionData] | None = None,
    gpdm_config: GPDMConfig | None = None,
    progress: ProgressFactory | None = None,
) -> ModelBank:
    """Add action N+1 to an independent bank: L2 once (Sec. 4.4).

    Only the new model is trained; the existing ``ActionModel`` objects (and so, on
    ``save`` into the same folder, their files) are kept as they are. The new paths and the
    reverse portals onto the earlier models go to the manifest.

    Parameters
    ----------
    bank : ModelBank  (kind "independent"; not modified)
    action : ActionData  (the new action; its features normalized by the bank's normalizer)
    path_feature_fn : PathFeatureFn, optional
    previous : list of ActionData, optional
        The bank's actions' training data in bank order; defaults to the data kept in memory
        by ``build_bank`` / ``add_action`` (a loaded bank has none: pass it).
    gpdm_config : GPDMConfig, optional
        Defaults to the config recorded in the bank's settings.
    progress : callable, optional
    """
    if bank.kind != "independent":
        raise ValueError(f"add_action needs an independent bank, this one is {bank.kind!r}")
    if action.name in bank.actions:
        raise ValueError(f"action {action.name!r} is already in the bank {bank.actions}")
    prev = previous if previous is not None else bank.training
    if prev is None:
        raise ValueError(
            "add_action: the bank holds no training data (a loaded bank); pass previous=[...] "
            f"with the ActionData of {bank.actions}"
        )
    if [a.name for a in prev] != list(bank.actions):
        raise ValueError(
            f"add_action: previous actions {[a.name for a in prev]} do not match the bank's "
            f"{bank.actions} (same names, same order)"
        )
    all_actions = list(prev) + [action]
    _check_actions(all_actions)
    config = gpdm_config if gpdm_config is not None else _config_from_settings(bank.settings)
    new = dataclasses.replace(
        bank,
        actions=list(bank.actions) + [action.name],
        settings=dict(bank.settings),
        models=[dataclasses.replace(m) for m in bank.models],  # shallow: same GPDM objects
        paths=list(bank.paths),
        portals=list(bank.portals),
        training=all_actions,
    )
    if path_feature_fn is None:
        new.settings["path_features"] = "linear-blend"
    model, paths, portals = _train_action_model(
        len(all_actions) - 1,
        all_actions,
        new,
        path_feature_fn,
        config,
        progress,
        bank.settings.get("path_options") or {},
    )
    new.models.append(model)
    new.paths.extend(paths)
    new.portals.extend(portals)
    _assemble_portals(new)
    return new


def linear_path_features(a: ActionData, b: ActionData, path: TransitionPath) -> np.ndarray:
    """Stand-in path features: the end frames' features blended linearly along the path.

    Row k of K gets (1 - k/(K-1)) f_a[i] + k/(K-1) f_b[j]; the paper interpolates surface
    voxels instead (Sec. 5.2, ``descriptors.path_features``).
    """
    k = len(path.poses)
    w = np.linspace(0.0, 1.0, k)[:, None]
    return (1.0 - w) * a.features[path.i] + w * b.features[path.j]


def _train_action_model(
    i: int,
    actions: list[ActionData],
    bank: ModelBank,
    path_feature_fn: PathFeatureFn | None,
    config: GPDMConfig,
    progress: ProgressFactory | None,
    path_options: dict,
) -> tuple[ActionModel, list[dict], list[dict]]:
    """L2 for action i: its paths to every j < i, then its GPDM. Returns the model, the new
    path records and the new portals (forward ones in i, reverse ones onto the earlier j)."""
    act = actions[i]
    feat_fn = path_feature_fn if path_feature_fn is not None else linear_path_features
    poses = _split(heading_free(act.motion.poses), act.clip_lengths)
    feats = _split(bank.normalize(act.features), act.clip_lengths)
    t = len(act.motion)
    info = {
        "action": [act.name] * t,
        "frame": list(range(t)),
        "synthetic": [False] * t,
        "path": [-1] * t,
        "path_index": [-1] * t,
        "other": [-1] * t,
    }
    paths: list[dict] = []
    portals: list[dict] = []
    next_id = len(bank.paths)
    n_rows = t
    skel = act.motion.skeleton  # transition_paths poses both clips on its first clip's skeleton
    pos_act = pose_frame_positions(act.motion, skel)
    for j in range(i):
        other = actions[j]
        pos_other = pose_frame_positions(other.motion, skel)
        for path in transition_paths(act.motion, other.motion, **path_options):
            src, dst, i_end, j_end = _path_ends(path, act, other, pos_act, pos_other)
            k = len(path.poses)
            n_synth = k - 2
            pid = next_id
            next_id += 1
            rec = {
                "id": pid,
                "from": src.name,
                "to": dst.name,
                "i": int(path.i),
                "j": int(path.j),
                "n_synth": int(n_synth),
                "model": i,
                "other_model": j,
                "samples": [n_rows, n_rows + max(n_synth, 0)],
                "end_in_model": i_end,
                "end_in_other": j_end,
            }
            paths.append(rec)
            if n_synth <= 0:
                # adjacent end frames: link the two real samples both ways
                portals.append(_portal(i, i_end, j, j_end, pid))
                portals.append(_portal(j, j_end, i, i_end, pid))
                continue
            f_raw = np.asarray(feat_fn(src, dst, path), dtype=np.float64)
            if f_raw.shape != (k, act.features.shape[1]):
                raise ValueError(
                    f"path_feature_fn for path {src.name}[{path.i}] -> {dst.name}[{path.j}]: "
                    f"expected ({k}, {act.features.shape[1]}) features, got {f_raw.shape}"
                )
            if not np.all(np.isfinite(f_raw)):
                raise ValueError(
                    f"path_feature_fn for path {src.name}[{path.i}] -> {dst.name}[{path.j}]: "
                    "non-finite features"
                )
            poses.append(np.asarray(path.poses[1:-1], dtype=np.float64))
            feats.append(bank.normalize(f_raw[1:-1]))
            rows = np.arange(n_rows, n_rows + n_synth)
            info["action"] += [act.name] * n_synth
            info["frame"] += [-1] * n_synth
            info["synthetic"] += [True] * n_synth
            info["path"] += [pid] * n_synth
            info["path_index"] += list(range(1, k - 1))
            info["other"] += [j] * n_synth
            portals += [_portal(i, int(s), j, j_end, pid) for s in rows]
            # reverse: j's end frame -> the path sample adjacent to it
            adjacent = rows[0] if src is other else rows[-1]
            portals.append(_portal(j, j_end, i, int(adjacent), pid))
            n_rows += n_synth
    label = act.name
    t0 = time.perf_counter()
    gpdm, report = fit_gpdm(poses, feats, config, progress=progress(label) if progress else None)
    seconds = time.perf_counter() - t0
    model = _make_model(act.name, gpdm, info, _report_dict(report, seconds))
    return model, paths, portals


def _train_unified(
    actions: list[ActionData],
    bank: ModelBank,
    config: GPDMConfig,
    progress: ProgressFactory | None,
    path_options: dict,
    pair_weight: float | None,
    topological: bool,
) -> ActionModel:
    """M1 (no pairs) or M2 (pairs from the end points of every pair of actions)."""
    poses: list[np.ndarray] = []
    feats: list[np.ndarray] = []
    info: dict[str, list] = {
        k: [] for k in ("action", "frame", "synthetic", "path", "path_index", "other")
    }
    offsets = np.cumsum([0] + [len(a.motion) for a in actions])
    for a in actions:
        poses += _split(heading_free(a.motion.poses), a.clip_lengths)
        feats += _split(bank.normalize(a.features), a.clip_lengths)
        t = len(a.motion)
        info["action"] += [a.name] * t
        info["frame"] += list(range(t))
        info["synthetic"] += [False] * t
        for key in ("path", "path_index", "other"):
            info[key] += [-1] * t
    pairs = None
    kwargs: dict[str, Any] = {}
    if topological:
        ep_opts = _end_point_options(path_options)
        found = []
        for ia in range(len(actions)):
            # both clips on one skeleton, as transition_paths compares them
            skel = actions[ia].motion.skeleton
            pos_a = pose_frame_positions(actions[ia].motion, skel)
            for ib in range(ia + 1, len(actions)):
                pos_b = pose_frame_positions(actions[ib].motion, skel)
                for i, j in find_end_points(pos_a, pos_b, **ep_opts):
                    found.append((offsets[ia] + int(i), offsets[ib] + int(j)))
        pairs = np.asarray(found, dtype=np.int64).reshape(-1, 2)
        if len(pairs) == 0:
            names = [a.name for a in actions]
            raise ValueError(f"topological bank: no end-point pairs between any two of {names}")
        kwargs["pairs"] = pairs
        if pair_weight is None:
            pair_weight = default_pair_weight(np.concatenate(poses), config)
        config = dataclasses.replace(config, pair_weight=float(pair_weight))
        bank.settings["pair_weight"] = float(pair_weight)
        bank.settings["gpdm"] = _jsonable(dataclasses.asdict(config))
    t0 = time.perf_counter()
    gpdm, report = fit_gpdm(
        poses, feats, config, progress=progress("unified") if progress else None, **kwargs
    )
    seconds = time.perf_counter() - t0
    model = _make_model("unified", gpdm, info, _report_dict(report, seconds))
    model.pairs = pairs
    return model


# ---------------------------------------------------------------------------------------------
# helpers


PAIR_STD = 0.45


def default_pair_weight(poses: np.ndarray, config: GPDMConfig, pair_std: float = PAIR_STD) -> float:
    """Weight of the M2 pair term: D_eff / s^2 with s = ``pair_std`` x the latent rms.

    **Decided** (M2, Urtasun et al. 2007): the pair term pair_weight/2 ||x_a - x_b||^2 is a
    Gaussian prior of std s on the difference of a pair; the observation terms pull each
    latent point with a strength that grows with the number of observed dimensions, so (as
    the balanced GPDM does for its dynamics) the prior is multiplied by the effective
    observation dimension D_eff = (1 + feature_weight) x the active pose dimensions (fit_gpdm
    weighs the feature term as feature_weight times the pose term). s = 0.45 of the fixed
    latent rms halves the pairs' distance relative to the unified model (pair distance / mean
    latent distance 0.89 -> 0.43 on the demo) without distorting the pose map. Measured on
    the demo's test sequence (M2 RMS): s = 0.25 (weight ~1000) 137 mm, the pose GP's length
    scale shrinking by a third, while the unified model gets 49 mm; s = 0.45 (~300) 29 mm;
    s = 0.8 (~100) 36 mm.
    """
    active = int(
        (np.asarray(poses).std(0) > 1e-9 * max(np.asarray(poses).std(0).max(), 1e-300)).sum()
    )
    d_eff = (1.0 + config.feature_weight) * active
    return float(d_eff / (pair_std * config.latent_scale) ** 2)


def _check_actions(actions: list[ActionData]) -> None:
    names = [a.name for a in actions]
    if len(set(names)) != len(names):
        raise ValueError(f"action names must be unique, got {names}")
    dims = {a.features.shape[1] for a in actions}
    if len(dims) != 1:
        got = {a.name: a.features.shape[1] for a in actions}
        raise ValueError(f"all actions need features of one dimension, got {got}")
    for a in actions:
        if a.motion.poses.shape[1] != POSE_DIM:
            raise ValueError(f"action {a.name!r}: poses must be 51-D")


def _split(arr: np.ndarray, lengths: tuple[int, ...]) -> list[np.ndarray]:
    return list(np.split(np.asarray(arr, dtype=np.float64), np.cumsum(lengths)[:-1]))


def _path_ends(
    path: TransitionPath,
    act: ActionData,
    other: ActionData,
    pos_act: np.ndarray,
    pos_other: np.ndarray,
):
    """Direction of a path between ``act`` (model i) and ``other`` (j), from its end rows.

    ``pos_act`` / ``pos_other`` are the clips' ``pose_frame_positions`` on the skeleton the
    path was synthesized on. Returns (source action, destination action, end frame in act,
    end frame in other); ``path.i`` is the source's frame, ``path.j`` the destination's.
    """

    def gap(pa: np.ndarray, fa: int, pb: np.ndarray, fb: int) -> float:
        if not (0 <= fa < len(pa) and 0 <= fb < len(pb)):
            return np.inf
        return float(
            max(np.abs(path.positions[0] - pa[fa]).max(), np.abs(path.positions[-1] - pb[fb]).max())
        )

    forward = gap(pos_act, path.i, pos_other, path.j)  # act -> other
    backward = gap(pos_other, path.i, pos_act, path.j)  # other -> act
    if min(forward, backward) > 1e-6:
        raise ValueError(
            f"transition path between {act.name!r} and {other.name!r} (i={path.i}, j={path.j}): "
            "its first / last rows are not the end frames"
        )
    if forward <= backward:
        return act, other, int(path.i), int(path.j)
    return other, act, int(path.j), int(path.i)


def heading_free(poses: np.ndarray) -> np.ndarray:
    """(T, 51) poses with each frame's pelvis yaw about world z removed.

    The GPDMs learn per-frame heading-free poses, the convention of ``motion.paths`` (its path
    rows are heading-free), so real and synthesized samples of a model agree.
    """
    return remove_heading(np.asarray(poses, dtype=np.float64).reshape(-1, POSE_DIM))


def _portal(model: int, sample: int, target_model: int, target_sample: int, path: int) -> dict:
    return {
        "model": int(model),
        "sample": int(sample),
        "target_model": int(target_model),
        "target_sample": int(target_sample),
        "path": int(path),
    }


def _make_model(name: str, gpdm: GPDM, info: dict, report: dict) -> ActionModel:
    n = len(info["action"])
    x = np.asarray(_to_numpy(gpdm.X))
    if x.shape[0] != n:
        raise RuntimeError(f"model {name!r}: GPDM has {x.shape[0]} latent points for {n} samples")
    return ActionModel(
        name=name,
        gpdm=gpdm,
        sample_action=np.asarray(info["action"], dtype=str),
        sample_frame=np.asarray(info["frame"], dtype=np.int64),
        sample_is_synthetic=np.asarray(info["synthetic"], dtype=bool),
        sample_path=np.asarray(info["path"], dtype=np.int64),
        sample_path_index=np.asarray(info["path_index"], dtype=np.int64),
        sample_other_model=np.asarray(info["other"], dtype=np.int64),
        report=report,
    )


def _assemble_portals(bank: ModelBank) -> None:
    """Fill every model's portal arrays from ``bank.portals`` (first portal of a sample wins)."""
    for m in bank.models:
        d = m.latent.shape[1]
        m.portal_target_model = np.full(m.n_samples, -1, dtype=np.int64)
        m.portal_target_latent = np.full((m.n_samples, d), np.nan)
    for p in bank.portals:
        try:
            src = bank.models[p["model"]]
            dst = bank.models[p["target_model"]]
        except IndexError:
            raise BankFormatError(f"portal {p} names a model the bank does not have") from None
        s, t = p["sample"], p["target_sample"]
        if not (0 <= s < src.n_samples and 0 <= t < dst.n_samples):
            raise BankFormatError(f"portal {p} names a sample out of range")
        if src.portal_target_model[s] >= 0:
            continue
        src.portal_target_model[s] = p["target_model"]
        src.portal_target_latent[s] = dst.latent[t]


def _to_numpy(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _jsonable(obj: Any) -> Any:
    """Settings / reports -> JSON values (tuples to lists, numpy scalars to Python)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        obj = dataclasses.asdict(obj)
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist() if obj.size <= 64 else f"<array {obj.shape}>"
    if isinstance(obj, np.generic):
        return obj.item()
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if hasattr(obj, "item") and getattr(obj, "numel", lambda: 2)() == 1:
        return obj.item()  # a torch scalar
    return repr(obj)


def _report_dict(report: Any, seconds: float) -> dict:
    d = _jsonable(report) if report is not None else {}
    if not isinstance(d, dict):
        d = {"report": d}
    scalar = (bool, int, float, str, type(None))
    d = {
        k: v
        for k, v in d.items()
        if isinstance(v, scalar)
        or (isinstance(v, dict) and all(isinstance(x, scalar) for x in v.values()))
    }
    d["seconds"] = float(seconds)
    return d


def _config_from_settings(settings: dict) -> GPDMConfig:
    raw = dict(settings.get("gpdm") or {})
    fields = {f.name: f for f in dataclasses.fields(GPDMConfig)}
    kwargs = {}
    for k, v in raw.items():
        if k in fields:
            if isinstance(v, list):
                v = tuple(v)
            elif isinstance(v, dict):
                v = {kk: tuple(vv) if isinstance(vv, list) else vv for kk, vv in v.items()}
            kwargs[k] = v
    return GPDMConfig(**kwargs)


def _end_point_options(path_options: dict) -> dict:
    """The subset of the path options that ``find_end_points`` accepts."""
    import inspect

    params = inspect.signature(find_end_points).parameters
    if any(p.kind == p.VAR_KEYWORD for p in params.values()):
        return dict(path_options)
    return {k: v for k, v in path_options.items() if k in params}


# ---------------------------------------------------------------------------------------------
# files


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _write_model_files(model: ActionModel, folder: Path, stem: str) -> dict:
    """GPDM file and sample-info file of one model into ``folder`` (temp names, then rename)."""
    gpdm_name, samples_name = f"{stem}.gpdm", f"{stem}.samples.npz"
    tmp_g = folder / f".{gpdm_name}.tmp"
    model.gpdm.save(tmp_g)
    tmp_s = folder / f".{samples_name}.tmp.npz"
    np.savez(
        tmp_s,
        sample_action=model.sample_action,
        sample_frame=model.sample_frame,
        sample_is_synthetic=model.sample_is_synthetic,
        sample_path=model.sample_path,
        sample_path_index=model.sample_path_index,
        sample_other_model=model.sample_other_model,
        pairs=model.pairs if model.pairs is not None else np.zeros((0, 2), np.int64),
        has_pairs=np.array(model.pairs is not None),
    )
    os.replace(tmp_g, folder / gpdm_name)
    os.replace(tmp_s, folder / samples_name)
    return {
        "gpdm": gpdm_name,
        "samples": samples_name,
        "sha256": {
            gpdm_name: _sha256(folder / gpdm_name),
            samples_name: _sha256(folder / samples_name),
        },
    }


def _manifest(bank: ModelBank, entries: list[dict]) -> dict:
    return {
        "format_version": FORMAT_VERSION,
        "kind": bank.kind,
        "feature_type": bank.feature_type,
        "actions": list(bank.actions),
        "normalizer": _jsonable(bank.normalizer.to_dict()),
        "codebook": _jsonable_full(bank.codebook),
        "settings": _jsonable(bank.settings),
        "paths": _jsonable(bank.paths),
        "portals": _jsonable(bank.portals),
        "models": entries,
    }


def _jsonable_full(obj: Any) -> Any:
    """Like ``_jsonable`` but keeps large arrays (codebooks, normalizers) as nested lists."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, dict):
        return {str(k): _jsonable_full(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable_full(v) for v in obj]
    return _jsonable(obj)


def _write_json(path: Path, obj: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1)
        f.write("\n")
    os.replace(tmp, path)


def save_bank(bank: ModelBank, directory: str | Path) -> None:
    """Write ``bank`` to ``directory`` atomically.

    Into a folder that already holds a bank: every model whose recorded file is there
    unchanged (same name, same sha256) is left untouched, the others are written to temp
    files and renamed, and the manifest is replaced last. Into a new (or empty) folder: all is
    written into a temp folder beside it, which is then renamed into place.
    """
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise ValueError(f"{d}: not a folder")
    existing = d / MANIFEST
    if d.exists() and any(d.iterdir()) and not existing.is_file():
        raise ValueError(
            f"{d}: folder is not empty and holds no {MANIFEST}; refusing to write a bank there"
        )
    stems = [f"model_{k:02d}_{_safe(m.name)}" for k, m in enumerate(bank.models)]

    if existing.is_file():
        entries = []
        for model, stem in zip(bank.models, stems):
            files = model._files
            if (
                files is not None
                and files["gpdm"] == f"{stem}.gpdm"
                and all(
                    (d / n).is_file() and _sha256(d / n) == h for n, h in files["sha256"].items()
                )
            ):
                entry = files
            else:
                entry = _write_model_files(model, d, stem)
                model._files = entry
            entries.append(_entry(model, entry))
        _write_json(existing, _manifest(bank, entries))
        # model files of an earlier bank in this folder that the new manifest no longer lists
        listed = {n for e in entries for n in e["sha256"]}
        for p in d.glob("model_*"):
            if p.name not in listed and (p.name.endswith(".gpdm") or p.name.endswith(".samples.npz")):
                p.unlink()
        return

    d.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{d.name}.tmp-", dir=d.parent))
    try:
        entries = []
        for model, stem in zip(bank.models, stems):
            entry = _write_model_files(model, tmp, stem)
            entries.append((model, entry))
        _write_json(tmp / MANIFEST, _manifest(bank, [_entry(m, e) for m, e in entries]))
        if d.exists():
            d.rmdir()  # empty (checked above)
        os.replace(tmp, d)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    for model, entry in entries:
        model._files = entry


def _entry(model: ActionModel, files: dict) -> dict:
    return {
        "name": model.name,
        **files,
        "n_samples": model.n_samples,
        "report": _jsonable(model.report),
    }


def load_bank(directory: str | Path, expect_feature_type: str | None = None) -> ModelBank:
    """Read a bank written by ``ModelBank.save``.

    Raises
    ------
    BankFormatError
        Missing or unreadable manifest, another format version, another feature type than
        ``expect_feature_type``, a missing model file or one changed since it was saved (the
        message names the file).
    """
    d = Path(directory)
    mpath = d / MANIFEST
    try:
        with open(mpath) as f:
            man = json.load(f)
    except FileNotFoundError:
        raise BankFormatError(f"{mpath}: no bank manifest here") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise BankFormatError(f"{mpath}: unreadable bank manifest ({exc})") from exc
    if not isinstance(man, dict):
        raise BankFormatError(f"{mpath}: not a bank manifest")
    version = man.get("format_version")
    if version != FORMAT_VERSION:
        raise BankFormatError(
            f"{mpath}: bank format version {version!r}, this hulltrack reads version "
            f"{FORMAT_VERSION}; retrain the bank"
        )
    ftype = man.get("feature_type")
    if expect_feature_type is not None and ftype != expect_feature_type:
        raise BankFormatError(
            f"{mpath}: bank was trained on {ftype!r} features, expected {expect_feature_type!r}"
        )
    try:
        kind = man["kind"]
        if kind not in KINDS or ftype not in FEATURE_TYPES:
            raise BankFormatError(f"{mpath}: unknown bank kind {kind!r} or feature type {ftype!r}")
        models = []
        for entry in man["models"]:
            models.append(_load_model(d, entry))
        bank = ModelBank(
            kind=kind,
            feature_type=ftype,
            actions=list(man["actions"]),
            normalizer=FeatureNormalizer.from_dict(man["normalizer"]),
            codebook=man.get("codebook"),
            settings=dict(man.get("settings") or {}),
            models=models,
            paths=list(man.get("paths") or []),
            portals=list(man.get("portals") or []),
            format_version=version,
        )
    except KeyError as exc:
        raise BankFormatError(f"{mpath}: manifest lacks {exc}") from None
    _assemble_portals(bank)
    return bank


def _load_model(d: Path, entry: dict) -> ActionModel:
    for name, digest in entry["sha256"].items():
        p = d / name
        if not p.is_file():
            raise BankFormatError(f"{p}: model file listed in the manifest is missing")
        if _sha256(p) != digest:
            raise BankFormatError(f"{p}: file changed since the bank was saved (sha256 mismatch)")
    gpdm = GPDM.load(d / entry["gpdm"])
    spath = d / entry["samples"]
    try:
        with np.load(spath) as z:
            info = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise BankFormatError(f"{spath}: unreadable sample file ({exc})") from exc
    model = ActionModel(
        name=entry["name"],
        gpdm=gpdm,
        sample_action=info["sample_action"].astype(str),
        sample_frame=info["sample_frame"].astype(np.int64),
        sample_is_synthetic=info["sample_is_synthetic"].astype(bool),
        sample_path=info["sample_path"].astype(np.int64),
        sample_path_index=info["sample_path_index"].astype(np.int64),
        sample_other_model=info["sample_other_model"].astype(np.int64),
        pairs=info["pairs"].astype(np.int64) if bool(info["has_pairs"]) else None,
        report=dict(entry.get("report") or {}),
    )
    if model.latent.shape[0] != model.n_samples:
        raise BankFormatError(
            f"{spath}: {model.n_samples} samples but {d / entry['gpdm']} has "
            f"{model.latent.shape[0]} latent points"
        )
    model._files = {
        "gpdm": entry["gpdm"],
        "samples": entry["samples"],
        "sha256": dict(entry["sha256"]),
    }
    return model

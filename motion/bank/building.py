"""Training a model bank: L1-L3 of Sec. 4.4 (``independent``), and the unified baselines M1 / M2.

Kinds (``registry.BANK_KINDS``)
-------------------------------
``independent`` (M3, M4 and M5 share it): L1-L3 of Sec. 4.4. For action i (in the given
order) and every earlier action j < i the transition paths between i and j are synthesized in
both directions (``motion.paths.transition_paths``), their features computed by the caller's
``path_feature_fn``, and model i is trained on action i's own frames plus all of those
synthesized samples. Model j is never touched again: adding action N+1 (``add_action``) runs
L2 once and leaves every other model (and so its files) as it is.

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
  A path with n_synth = 0 adds no sample (only portals, portals.py).
- Portals: portals.py (which samples a path links, in which direction).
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
  on the first one's skeleton, as ``transition_paths`` compares them, with the bank's
  ``PathOptions``); the weight is ``default_pair_weight`` (D_eff / (0.45 latent rms)^2)
  unless given.
- Path features. ``path_feature_fn(a, b, path)`` returns (K, F) raw features for the K rows of
  a path from action a to action b. When it is None, a crude stand-in blends the two end
  features linearly along the path (the paper interpolates surface voxels instead, Sec. 5.2).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from hulltrack.descriptors.normalize import VOLUME_GROUPS, FeatureNormalizer
from hulltrack.motion.bank.portals import PathRecord, Portal, path_portals
from hulltrack.motion.bank.records import (
    ActionData,
    ActionModel,
    ModelBank,
    PathFeatureFn,
    ProgressFactory,
)
from hulltrack.motion.gpdm import GPDM, GPDMConfig, fit_gpdm
from hulltrack.motion.paths import (
    PathOptions,
    TransitionPath,
    find_end_points,
    pose_frame_positions,
    transition_paths,
)
from hulltrack.motion.registry import BANK_KINDS, FEATURE_TYPES
from hulltrack.motion.skeleton import POSE_DIM, remove_heading

__all__ = ["PAIR_STD", "add_action", "build_bank", "default_pair_weight", "heading_free",
           "linear_path_features"]

PAIR_STD = 0.45


def build_bank(
    actions: list[ActionData],
    kind: str = "independent",
    feature_type: str = "volume",
    path_feature_fn: PathFeatureFn | None = None,
    gpdm_config: GPDMConfig | None = None,
    codebook: dict | None = None,
    progress: ProgressFactory | None = None,
    *,
    path_options: PathOptions | None = None,
    pair_weight: float | None = None,
    normalizer: FeatureNormalizer | None = None,
) -> ModelBank:
    """Train a model bank (Sec. 4.4 L1-L3 for ``independent``; M1 / M2 baselines).

    Parameters
    ----------
    actions : list of ActionData, in training order (L1's order)
    kind : one of ``registry.BANK_KINDS``
    feature_type : one of ``registry.FEATURE_TYPES``
    path_feature_fn : PathFeatureFn, optional
        Features of the synthesized path rows (independent only); linear blend of the end
        features when None.
    gpdm_config : GPDMConfig, optional
        Defaults to ``GPDMConfig()``; the same config trains every model.
    codebook : dict, optional
        The shape-context codebook (``Codebook.to_dict()``), stored with the bank.
    progress : callable, optional
        ``progress(label)`` -> the ``progress`` argument of ``fit_gpdm`` for that model.
    path_options : PathOptions, optional
        The transition paths' settings (independent) and the end points' (topological);
        stored in the settings and reused by ``add_action``. Defaults to ``PathOptions()``.
    pair_weight : float, optional
        Weight of the topological pair term (overrides ``gpdm_config.pair_weight``); by
        default ``default_pair_weight`` of the training poses.
    normalizer : FeatureNormalizer, optional
        The Eq. 1 normalization's settings (fitted here, on the actions' real frames; its
        pose block on their joint positions). Defaults to ``FeatureNormalizer()``.
    """
    if kind not in BANK_KINDS:
        raise ValueError(f"unknown bank kind {kind!r}; expected one of {BANK_KINDS}")
    if feature_type not in FEATURE_TYPES:
        raise ValueError(f"unknown feature type {feature_type!r}; expected one of {FEATURE_TYPES}")
    if not actions:
        raise ValueError("build_bank needs at least one action")
    _check_actions(actions)
    config = gpdm_config if gpdm_config is not None else GPDMConfig()
    options = path_options if path_options is not None else PathOptions()
    # Eq. 1 normalization: real frames of these actions only (module docstring)
    raw = np.concatenate([a.features for a in actions])
    groups = (
        VOLUME_GROUPS if feature_type == "volume" and raw.shape[1] == len(VOLUME_GROUPS) else None
    )
    normalizer = dataclasses.replace(normalizer if normalizer is not None
                                     else FeatureNormalizer())
    targets = labels = None
    if normalizer.pose_weight > 0:
        targets = np.concatenate([pose_frame_positions(a.motion).reshape(len(a.motion), -1)
                                  for a in actions])
        if normalizer.pose_within:
            labels = np.repeat(np.arange(len(actions)), [len(a.motion) for a in actions])
    normalizer.fit(raw, groups, targets=targets, target_groups=labels)
    settings = {
        "gpdm": config.to_dict(),
        "path_options": options.to_dict(),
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
                i, actions, bank, path_feature_fn, config, progress, options
            )
            bank.models.append(model)
            bank.paths.extend(paths)
            bank.portals.extend(portals)
    else:
        bank.models.append(
            _train_unified(
                actions, bank, config, progress, options, pair_weight,
                topological=(kind == "topological"),
            )
        )
    bank.link_portals()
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

    Only the new model is trained; the existing ``ActionModel`` objects keep their GPDMs and
    sample arrays as they are (so saving into the bank's folder leaves their files
    byte-identical). The new paths and the reverse portals onto the earlier models go to the
    bank's lists (the manifest).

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
    config = (gpdm_config if gpdm_config is not None
              else GPDMConfig.from_dict(bank.settings.get("gpdm") or {}))
    options = PathOptions.from_dict(bank.settings.get("path_options") or {})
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
        len(all_actions) - 1, all_actions, new, path_feature_fn, config, progress, options
    )
    new.models.append(model)
    new.paths.extend(paths)
    new.portals.extend(portals)
    new.link_portals()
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
    options: PathOptions,
) -> tuple[ActionModel, list[PathRecord], list[Portal]]:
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
    paths: list[PathRecord] = []
    portals: list[Portal] = []
    next_id = len(bank.paths)
    n_rows = t
    skel = act.motion.skeleton  # transition_paths poses both clips on its first clip's skeleton
    pos_act = pose_frame_positions(act.motion, skel)
    for j in range(i):
        other = actions[j]
        pos_other = pose_frame_positions(other.motion, skel)
        for path in transition_paths(act.motion, other.motion, options,
                                     clips_a=act.clip_lengths, clips_b=other.clip_lengths):
            src, dst, i_end, j_end = _path_ends(path, act, other, pos_act, pos_other)
            k = len(path.poses)
            n_synth = k - 2
            rec = PathRecord(
                id=next_id,
                source=src.name,
                target=dst.name,
                i=int(path.i),
                j=int(path.j),
                n_synth=int(n_synth),
                model=i,
                other_model=j,
                samples=(n_rows, n_rows + max(n_synth, 0)),
                end_in_model=i_end,
                end_in_other=j_end,
            )
            next_id += 1
            paths.append(rec)
            if n_synth > 0:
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
                info["action"] += [act.name] * n_synth
                info["frame"] += [-1] * n_synth
                info["synthetic"] += [True] * n_synth
                info["path"] += [rec.id] * n_synth
                info["path_index"] += list(range(1, k - 1))
                info["other"] += [j] * n_synth
                n_rows += n_synth
            portals += path_portals(rec, other.name)
    t0 = time.perf_counter()
    gpdm, report = fit_gpdm(poses, feats, config, progress=progress(act.name) if progress else None)
    seconds = time.perf_counter() - t0
    model = _make_model(act.name, gpdm, info, _report_dict(report, seconds))
    return model, paths, portals


def _train_unified(
    actions: list[ActionData],
    bank: ModelBank,
    config: GPDMConfig,
    progress: ProgressFactory | None,
    options: PathOptions,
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
        found = []
        for ia in range(len(actions)):
            # both clips on one skeleton, as transition_paths compares them
            skel = actions[ia].motion.skeleton
            pos_a = pose_frame_positions(actions[ia].motion, skel)
            for ib in range(ia + 1, len(actions)):
                pos_b = pose_frame_positions(actions[ib].motion, skel)
                for i, j in find_end_points(pos_a, pos_b, **options.end_point_kwargs(),
                                            clips_a=actions[ia].clip_lengths,
                                            clips_b=actions[ib].clip_lengths):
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
        bank.settings["gpdm"] = config.to_dict()
    t0 = time.perf_counter()
    gpdm, report = fit_gpdm(
        poses, feats, config, progress=progress("unified") if progress else None, **kwargs
    )
    seconds = time.perf_counter() - t0
    model = _make_model("unified", gpdm, info, _report_dict(report, seconds))
    model.pairs = pairs
    return model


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


def heading_free(poses: np.ndarray) -> np.ndarray:
    """(T, 51) poses with each frame's pelvis yaw about world z removed.

    The GPDMs learn per-frame heading-free poses, the convention of ``motion.paths`` (its path
    rows are heading-free), so real and synthesized samples of a model agree.
    """
    return remove_heading(np.asarray(poses, dtype=np.float64).reshape(-1, POSE_DIM))


# ---------------------------------------------------------------------------------------------
# helpers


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
) -> tuple[ActionData, ActionData, int, int]:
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


def _make_model(name: str, gpdm: GPDM, info: dict, report: dict) -> ActionModel:
    return ActionModel(
        name=name,
        gpdm=gpdm,
        sample_action=info["action"],
        sample_frame=info["frame"],
        sample_is_synthetic=info["synthetic"],
        sample_path=info["path"],
        sample_path_index=info["path_index"],
        sample_other_model=info["other"],
        report=report,
    )


def _scalar(v: Any) -> Any:
    """numpy and torch scalars as Python numbers (the report's values are plain)."""
    if isinstance(v, np.generic):
        return v.item()
    if hasattr(v, "item") and getattr(v, "numel", lambda: 2)() == 1:
        return v.item()  # a torch scalar
    return v


def _report_dict(report: Any, seconds: float) -> dict:
    """The scalar entries of ``fit_gpdm``'s report (and dicts of scalars), plus the seconds."""
    scalar = (bool, int, float, str, type(None))
    d = {}
    for k, v in (report or {}).items():
        v = {kk: _scalar(x) for kk, x in v.items()} if isinstance(v, dict) else _scalar(v)
        if isinstance(v, scalar) or (isinstance(v, dict)
                                     and all(isinstance(x, scalar) for x in v.values())):
            d[str(k)] = v
    d["seconds"] = float(seconds)
    return d

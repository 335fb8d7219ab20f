"""The records of a model bank: a training action, one trained model, and the bank.

``ModelBank`` and ``ActionModel`` keep only ``to_dict`` / ``from_dict`` (arrays, tensors and
plain values); the bank folder format (manifest, model files, hashes) is
tools/io/bank_file.py.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from hulltrack.descriptors.normalize import FeatureNormalizer
from hulltrack.motion.bank.portals import PathRecord, Portal, portal_arrays
from hulltrack.motion.gpdm import GPDM
from hulltrack.motion.paths import TransitionPath
from hulltrack.motion.registry import BANK_KINDS, FEATURE_TYPES
from hulltrack.motion.skeleton import Motion

__all__ = ["SAMPLE_FIELDS", "ActionData", "ActionModel", "ModelBank", "PathFeatureFn",
           "ProgressFactory"]

PathFeatureFn = Callable[["ActionData", "ActionData", TransitionPath], np.ndarray]
"""(action a, action b, path from a to b) -> (K, F) RAW features of the K rows of the path;
its first and last rows are the end frames' own features."""

ProgressFactory = Callable[[str], Any]
"""label (the action name, or "unified") -> the ``progress`` callback of ``fit_gpdm`` for that
model, ``callback(iteration, max_iter, objective)`` (e.g. one tqdm bar per action), or None."""

SAMPLE_FIELDS: dict[str, type] = {
    "sample_action": str,
    "sample_frame": np.int64,
    "sample_is_synthetic": bool,
    "sample_path": np.int64,
    "sample_path_index": np.int64,
    "sample_other_model": np.int64,
}
"""The per-sample arrays of an ``ActionModel`` and their dtypes."""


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
    clip_lengths : sequence of int, optional
        Split of the T frames, in order, into clips (each its own GPDM sequence); one
        sequence when None.

    What else a ``PathFeatureFn`` needs per action (hulls, contours, a camera) the caller
    keeps itself, looked up by ``name``.
    """

    name: str
    motion: Motion
    features: np.ndarray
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

    def __post_init__(self) -> None:
        for f, dtype in SAMPLE_FIELDS.items():
            setattr(self, f, np.asarray(getattr(self, f), dtype=dtype))
        n = self.gpdm.n_frames
        lengths = {f: len(getattr(self, f)) for f in SAMPLE_FIELDS}
        if set(lengths.values()) != {n}:
            raise ValueError(
                f"model {self.name!r}: the GPDM has {n} latent points, the sample arrays "
                f"{lengths} entries"
            )
        if self.pairs is not None:
            self.pairs = np.asarray(self.pairs, dtype=np.int64).reshape(-1, 2)

    @property
    def n_samples(self) -> int:
        return len(self.sample_action)

    @property
    def latent(self) -> np.ndarray:
        """(N, d) latent points of the training samples."""
        return self.gpdm.X.detach().cpu().numpy().astype(np.float64, copy=False)

    def nearest_samples(self, x: np.ndarray) -> np.ndarray:
        """(P,) index of the training sample nearest (Euclidean, latent space) to each of the
        (P, d) points ``x``: the test of Sec. 4.3 step 2 (a KD-tree, built once)."""
        tree = self.__dict__.get("_tree")
        if tree is None:
            tree = self.__dict__["_tree"] = cKDTree(self.latent)
        if hasattr(x, "detach"):
            x = x.detach().cpu().numpy()
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.latent.shape[1])
        return tree.query(x)[1].astype(np.int64)

    def to_dict(self) -> dict[str, Any]:
        """``name``, ``gpdm`` (``GPDM.to_dict()``), the sample arrays (``SAMPLE_FIELDS``),
        ``pairs`` (an array or None) and ``report``; the portal arrays come from the bank."""
        return {
            "name": self.name,
            "gpdm": self.gpdm.to_dict(),
            **{f: getattr(self, f) for f in SAMPLE_FIELDS},
            "pairs": self.pairs,
            "report": dict(self.report),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ActionModel:
        """From ``to_dict``; KeyError / ValueError for a malformed dict."""
        return cls(
            name=str(d["name"]),
            gpdm=GPDM.from_dict(d["gpdm"]),
            **{f: d[f] for f in SAMPLE_FIELDS},
            pairs=d.get("pairs"),
            report=dict(d.get("report") or {}),
        )


@dataclass
class ModelBank:
    """A set of action models (or one unified model) with its normalization and paths.

    Attributes
    ----------
    kind : one of ``registry.BANK_KINDS``
    feature_type : one of ``registry.FEATURE_TYPES``
    actions : list of str, in training order
    normalizer : FeatureNormalizer
    codebook : dict or None  (shape-context codebook, ``Codebook.to_dict()``)
    settings : dict  (GPDM config, path options, pair weight, normalizer rule, and whatever
        the caller records, e.g. the training captures)
    models : list of ActionModel  (one per action, or one for unified / topological)
    paths : list of PathRecord  (independent banks: every synthesized path, by id)
    portals : list of Portal  (portals.py)
    training : list of ActionData or None
        The training data in memory (not saved), so that ``add_action`` can synthesize
        paths without being given the earlier actions again.
    """

    kind: str
    feature_type: str
    actions: list[str]
    normalizer: FeatureNormalizer
    codebook: dict | None
    settings: dict
    models: list[ActionModel]
    paths: list[PathRecord] = field(default_factory=list)
    portals: list[Portal] = field(default_factory=list)
    training: list[ActionData] | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.kind not in BANK_KINDS:
            raise ValueError(f"unknown bank kind {self.kind!r}; expected one of {BANK_KINDS}")
        if self.feature_type not in FEATURE_TYPES:
            raise ValueError(
                f"unknown feature type {self.feature_type!r}; expected one of {FEATURE_TYPES}"
            )

    @property
    def raw_feature_dim(self) -> int:
        """A frame's feature values before ``normalize`` (which may add a pose block)."""
        return self.normalizer.dim

    def normalize(self, features_raw: np.ndarray) -> np.ndarray:
        """Raw features (..., F) -> the normalized features the models were trained on."""
        f = np.asarray(features_raw, dtype=np.float64)
        z = np.asarray(self.normalizer.transform(f.reshape(-1, f.shape[-1])))
        return z.reshape(*f.shape[:-1], z.shape[-1])

    def model_index(self, action: str) -> int:
        """Index of the model of ``action`` (independent) or 0 (unified / topological)."""
        if self.kind != "independent":
            if action not in self.actions:
                raise KeyError(f"action {action!r} not in bank {self.actions}")
            return 0
        return [m.name for m in self.models].index(action)

    def pose_labels(self, k: int) -> np.ndarray:
        """(N,) the action whose poses each sample of model k shows: a real sample's own
        action; a synthesized sample of a path from a to b (Sec. 4.2) a in the first half of
        the path's rows and b in the second, the half it is nearer to (a path's end rows are
        real frames of a and b). The tracker names a selected action by these labels, as the
        unified models' samples name theirs."""
        m = self.models[k]
        labels = np.asarray(m.sample_action, dtype=object).copy()
        rows = np.flatnonzero(np.asarray(m.sample_path) >= 0)
        for r in rows:
            rec = self.paths[int(m.sample_path[r])]
            frac = float(m.sample_path_index[r]) / (rec.n_synth + 1)
            labels[r] = rec.source if frac < 0.5 else rec.target
        return labels.astype(str)

    def training_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """The real training frames of every model (no synthesized path sample), in model
        order: (R, Dp) poses (``GPDM.training_poses``) and (R,) their actions. What the
        representation floor (``tracker.budget.representation_floor_mm``) searches when only
        the bank is at hand."""
        poses, labels = [], []
        for m in self.models:
            real = ~np.asarray(m.sample_is_synthetic, dtype=bool)
            poses.append(m.gpdm.training_poses().detach().cpu().numpy()[real])
            labels.append(np.asarray(m.sample_action, dtype=object)[real])
        return np.concatenate(poses), np.concatenate(labels).astype(str)

    def link_portals(self) -> None:
        """Fill every model's portal arrays from ``portals`` (portals.py, first one wins)."""
        arrays = portal_arrays([m.latent for m in self.models], self.portals)
        for m, (target, latent) in zip(self.models, arrays):
            m.portal_target_model, m.portal_target_latent = target, latent

    def to_dict(self) -> dict[str, Any]:
        """Plain values and arrays: ``kind``, ``feature_type``, ``actions``, ``normalizer``
        (``FeatureNormalizer.to_dict()``), ``codebook``, ``settings``, ``paths`` and
        ``portals`` (their ``to_dict()``), ``models`` (``ActionModel.to_dict()``)."""
        return {
            "kind": self.kind,
            "feature_type": self.feature_type,
            "actions": list(self.actions),
            "normalizer": self.normalizer.to_dict(),
            "codebook": self.codebook,
            "settings": dict(self.settings),
            "paths": [p.to_dict() for p in self.paths],
            "portals": [p.to_dict() for p in self.portals],
            "models": [m.to_dict() for m in self.models],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelBank:
        """From ``to_dict``, with the portal arrays linked; KeyError / ValueError / TypeError
        for a malformed dict."""
        bank = cls(
            kind=d["kind"],
            feature_type=d["feature_type"],
            actions=[str(a) for a in d["actions"]],
            normalizer=FeatureNormalizer.from_dict(d["normalizer"]),
            codebook=d.get("codebook"),
            settings=dict(d.get("settings") or {}),
            models=[ActionModel.from_dict(m) for m in d["models"]],
            paths=[PathRecord.from_dict(p) for p in d.get("paths") or []],
            portals=[Portal.from_dict(p) for p in d.get("portals") or []],
        )
        bank.link_portals()
        return bank

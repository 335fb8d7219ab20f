"""Feature normalization for the particle likelihood (paper Eq. 1).

Eq. 1 weighs a particle by ``exp(-w_o ||f_O(p) - f||^2)`` with w_o = 0.5. On raw 1152-D volume
descriptors (counts in the tens, distances in metres) the squared distance is in the
thousands, every weight underflows to 0 and the one large dimension group drowns the other.
NOTES.md "Likelihood of a particle" asks to **decide** the normalization:

1. per-dimension standardization ``(f - mean) / std`` on the training features, with a floor
   on the std: ``std_d >= floor_frac * median(positive stds of d's group)`` (and an absolute
   ``1e-12``), ``floor_frac = 1`` by default, ``groups`` (e.g. ``VOLUME_GROUPS``: counts vs
   distances) keeping the floor relative to dimensions of the same kind. Bins that hardly
   vary in training (a bin that rarely fills, a torso bin whose count barely changes) would
   otherwise be blown up to unit variance, and what they then carry is mostly the carving's
   aliasing noise. Measured on CMU 35 walk + jog hulls (1024x768 studio, 128^3 grid): with the
   floor at the median std the median distance between training frames is 4.5x the
   nearest-neighbour distance, against 3.3x with a floor of 0.1 x the median, at the same
   noise floor (the same pose carved a sub-voxel shift apart: 0.41 vs 0.42).
2. a global scale ``g`` so that the **median squared nearest-neighbour distance between
   training frames is ``target_nn_sq`` (1.0)**: then a particle that predicts a feature as
   close as the nearest other training frame gets exp(-0.5) ~ 0.6, and typical squared
   distances between unrelated frames land in the tens to hundreds: exp(-0.5 d^2) neither
   underflows (float64 stops at d^2 ~ 1490) nor is flat. Frames are compared with each other
   only (a frame is not its own neighbour); exact duplicates are skipped; with more than
   ``max_frames`` training frames a seeded subsample sets the scale.

3. optionally (``pose_weight`` alpha > 0; 0, the paper's plain distance, by default), a
   **pose block**: K more values per frame, ``Z @ W``, the ridge regression of the training
   frames' root-relative joint positions (``fit(..., targets=)``) on their standardized
   features Z. Eq. 1's squared distance then adds, to the plain one, a distance between the
   poses the two features predict, weighed so that over pairs of training frames its median
   is alpha times the plain distance's median. The plain distance weighs every bin alike,
   and the trunk's many bins change with the hull's carving and a subject's girth as much as
   the arms' few bins change with the pose; the regression weighs bins by what they say
   about the pose. It is linear, fitted on the bank's own frames, and learned once per bank
   (``add_action`` keeps it). The ridge is ``pose_ridge`` times the mean eigenvalue of Z'Z;
   ``pose_within`` fits it within each action only (``fit``'s ``target_groups``).

``transform(F) = [Z, Z @ W] / g`` with ``Z = (F - mean) / std`` (no W: ``Z / g``);
``inverse_transform`` undoes it. The fitted state is JSON-able (``to_dict`` / ``from_dict``)
and is stored with the model bank.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from scipy.spatial.distance import pdist

# counts (0) and mean distances (1) of the 16 x 36 volume descriptor (descriptors/volume.py
# re-exports FeatureNormalizer, so this module does not import it back)
VOLUME_GROUPS = np.repeat([0, 1], 16 * 36)


def nn_sq_distances(F: np.ndarray, chunk: int = 512) -> np.ndarray:
    """(T,) squared Euclidean distance of each row of F to its nearest *other* distinct row.

    Rows with no distinct other row get ``inf``. Blocked matrix products keep the memory at
    ``chunk x T``.
    """
    F = np.asarray(F, dtype=np.float64)
    t = len(F)
    sq = np.einsum("ij,ij->i", F, F)
    out = np.full(t, np.inf)
    for s in range(0, t, chunk):
        blk = F[s:s + chunk]
        d2 = sq[s:s + chunk, None] + sq[None, :] - 2.0 * blk @ F.T
        np.maximum(d2, 0.0, out=d2)
        # duplicates (self included) are not neighbours: relative tolerance for rounding
        tol = 1e-9 * (sq[s:s + chunk, None] + sq[None, :] + 1.0)
        d2[d2 <= tol] = np.inf
        out[s:s + chunk] = d2.min(axis=1)
    return out


@dataclass
class FeatureNormalizer:
    """Per-dimension standardization with a std floor, then a global nearest-neighbour scale.

    Parameters
    ----------
    floor_frac : std floor as a fraction of the median positive std of the dimension's group.
    target_nn_sq : the median squared nearest-neighbour distance of the normalized training
        frames.
    max_frames : at most this many frames (seeded subsample) set the global scale.
    seed : seed of that subsample.
    pose_weight : alpha of the pose block (module docstring, 3); 0: no block.
    pose_ridge : the pose regression's ridge, relative to the mean eigenvalue of Z'Z.
    pose_within : the caller fits the regression within each action (``fit``'s
        ``target_groups``). Off by default: on the tuning sets the regression across actions
        helped every method more (docs/results/decisions.md, "The pose block").
    """

    floor_frac: float = 1.0
    target_nn_sq: float = 1.0
    max_frames: int = 4000
    seed: int = 0
    mean: np.ndarray | None = field(default=None, repr=False)
    std: np.ndarray | None = field(default=None, repr=False)
    scale: float = 1.0
    pose_weight: float = 0.0
    pose_ridge: float = 0.005
    pose_within: bool = False
    pose_map: np.ndarray | None = field(default=None, repr=False)

    @property
    def fitted(self) -> bool:
        return self.mean is not None

    @property
    def dim(self) -> int:
        """D, the raw features' dimension."""
        self._check_fitted()
        return int(self.mean.shape[0])

    @property
    def out_dim(self) -> int:
        """The normalized features' dimension: D, plus K with a pose block."""
        return self.dim + (0 if self.pose_map is None else int(self.pose_map.shape[1]))

    def fit(self, F: np.ndarray, groups: np.ndarray | None = None,
            targets: np.ndarray | None = None,
            target_groups: np.ndarray | None = None) -> FeatureNormalizer:
        """Fit on training features F (T, D), T >= 2; returns self.

        ``groups`` : optional (D,) integer labels; the std floor is computed per group.
        ``targets`` : (T, K) what the pose block predicts (each frame's root-relative joint
        positions); needed when ``pose_weight > 0``, ignored otherwise.
        ``target_groups`` : optional (T,) labels (each frame's action): the regression then
        learns from the variation within each group only (features and targets centred per
        group), so that what tells groups apart (in a bank of several subjects, often who
        performs the action) cannot stand in for the pose.
        """
        if self.pose_weight < 0 or not np.isfinite(self.pose_weight):
            raise ValueError(f"FeatureNormalizer: pose_weight must be >= 0, got {self.pose_weight}")
        F = np.asarray(F, dtype=np.float64)
        if F.ndim != 2 or len(F) < 2:
            raise ValueError(f"FeatureNormalizer.fit: need (T >= 2, D) features, got {F.shape}")
        if not np.all(np.isfinite(F)):
            bad = np.unique(np.nonzero(~np.isfinite(F))[0])
            raise ValueError(f"FeatureNormalizer.fit: non-finite features in frames {bad[:10].tolist()}")
        d = F.shape[1]
        groups = np.zeros(d, dtype=int) if groups is None else np.asarray(groups)
        if groups.shape != (d,):
            raise ValueError(f"FeatureNormalizer.fit: groups must be ({d},), got {groups.shape}")
        mean = F.mean(axis=0)
        std = F.std(axis=0)
        floor = np.full(d, 1e-12)
        for g in np.unique(groups):
            sel = groups == g
            pos = std[sel][std[sel] > 0]
            if pos.size:
                floor[sel] = max(1e-12, self.floor_frac * float(np.median(pos)))
        self.mean, self.std, self.scale = mean, np.maximum(std, floor), 1.0
        self.pose_map = None
        Z = (F - mean) / self.std
        rows = np.arange(len(Z))
        if len(Z) > self.max_frames:
            rows = np.sort(np.random.default_rng(self.seed).choice(len(Z), self.max_frames,
                                                                   replace=False))
        if self.pose_weight > 0:
            self.pose_map = self._pose_map(Z, targets, rows, target_groups)
            Z = np.concatenate([Z, Z @ self.pose_map], axis=1)
        self.scale = self._nn_scale(Z[rows])
        return self

    def _nn_scale(self, Z: np.ndarray) -> float:
        """Step 2: the global scale that puts the median nearest-neighbour distance at target."""
        nn = nn_sq_distances(Z)
        nn = nn[np.isfinite(nn)]
        med = float(np.median(nn)) if nn.size else 0.0
        return float(np.sqrt(med / self.target_nn_sq)) if med > 0 else 1.0

    def _pose_map(self, Z: np.ndarray, targets: np.ndarray | None, rows: np.ndarray,
                  target_groups: np.ndarray | None = None) -> np.ndarray:
        """Step 3: (D, K) ridge map from Z to the centred targets, weighed by alpha."""
        if targets is None:
            raise ValueError("FeatureNormalizer.fit: pose_weight > 0 needs the training "
                             "frames' targets (their joint positions)")
        Y = np.asarray(targets, dtype=np.float64)
        if Y.ndim != 2 or len(Y) != len(Z) or not np.all(np.isfinite(Y)):
            raise ValueError(f"FeatureNormalizer.fit: targets must be finite ({len(Z)}, K), "
                             f"got {Y.shape}")
        Zc, Yc = Z, Y - Y.mean(axis=0)      # Z is centred: its columns have mean 0
        if target_groups is not None:
            lab = np.asarray(target_groups)
            if lab.shape != (len(Z),):
                raise ValueError(f"FeatureNormalizer.fit: target_groups must be ({len(Z)},), "
                                 f"got {lab.shape}")
            onehot = np.eye(len(np.unique(lab)))[np.unique(lab, return_inverse=True)[1]]
            means = onehot / onehot.sum(axis=0)         # (T, G): each group's mean as a map
            Zc, Yc = Z - onehot @ (means.T @ Z), Y - onehot @ (means.T @ Y)
        gram = Zc.T @ Zc
        lam = self.pose_ridge * float(np.trace(gram)) / len(gram)
        gram[np.diag_indices_from(gram)] += max(lam, 1e-12)
        W = scipy.linalg.solve(gram, Zc.T @ Yc, assume_a="pos")
        # alpha: the block's median squared distance over training pairs against the plain one
        sub = rows[:: max(1, len(rows) // 1000)]
        plain, block = _pair_sq_median(Z[sub]), _pair_sq_median(Z[sub] @ W)
        if not (plain > 0 and block > 0):
            return W * 0.0
        return W * np.sqrt(self.pose_weight * plain / block)

    def _check_fitted(self) -> None:
        if self.mean is None:
            raise RuntimeError("FeatureNormalizer: not fitted (call fit or from_dict first)")

    def _check_dim(self, F: np.ndarray, what: str) -> np.ndarray:
        self._check_fitted()
        F = np.asarray(F, dtype=np.float64)
        if F.shape[-1] != self.mean.shape[0]:
            raise ValueError(f"FeatureNormalizer.{what}: features have {F.shape[-1]} dimensions, "
                             f"the normalizer was fitted on {self.mean.shape[0]}")
        return F

    def transform(self, F: np.ndarray) -> np.ndarray:
        """(..., D) raw features -> (..., out_dim) normalized features."""
        F = self._check_dim(F, "transform")
        if self.pose_map is None:
            return (F - self.mean) / (self.std * self.scale)
        Z = (F - self.mean) / self.std
        return np.concatenate([Z, Z @ self.pose_map], axis=-1) / self.scale

    def inverse_transform(self, Z: np.ndarray) -> np.ndarray:
        """(..., out_dim) normalized features -> (..., D) raw features (the pose block, a
        function of the rest, is dropped)."""
        self._check_fitted()
        Z = np.asarray(Z, dtype=np.float64)
        if Z.shape[-1] != self.out_dim:
            raise ValueError(f"FeatureNormalizer.inverse_transform: features have "
                             f"{Z.shape[-1]} dimensions, the normalizer gives {self.out_dim}")
        return Z[..., : self.dim] * (self.std * self.scale) + self.mean

    def to_dict(self) -> dict:
        """JSON-able state (lists and floats)."""
        self._check_fitted()
        return {
            "kind": "FeatureNormalizer",
            "floor_frac": self.floor_frac,
            "target_nn_sq": self.target_nn_sq,
            "max_frames": self.max_frames,
            "seed": self.seed,
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
            "scale": self.scale,
            "pose_weight": self.pose_weight,
            "pose_ridge": self.pose_ridge,
            "pose_within": self.pose_within,
            "pose_map": None if self.pose_map is None else self.pose_map.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict, expected_dim: int | None = None) -> FeatureNormalizer:
        """Rebuild from ``to_dict``; ``expected_dim`` checks the feature dimension."""
        try:
            norm = cls(floor_frac=float(d["floor_frac"]), target_nn_sq=float(d["target_nn_sq"]),
                       max_frames=int(d["max_frames"]), seed=int(d["seed"]),
                       mean=np.asarray(d["mean"], dtype=np.float64),
                       std=np.asarray(d["std"], dtype=np.float64), scale=float(d["scale"]),
                       # banks saved before the pose block have none
                       pose_weight=float(d.get("pose_weight", 0.0)),
                       pose_ridge=float(d.get("pose_ridge", 0.005)),
                       pose_within=bool(d.get("pose_within", False)))
            if d.get("pose_map") is not None:
                norm.pose_map = np.asarray(d["pose_map"], dtype=np.float64)
        except (KeyError, TypeError) as exc:
            raise ValueError(f"FeatureNormalizer.from_dict: malformed state ({exc!r})") from exc
        if norm.mean.ndim != 1 or norm.std.shape != norm.mean.shape or np.any(norm.std <= 0):
            raise ValueError("FeatureNormalizer.from_dict: mean/std must be equal-length, std > 0")
        if norm.pose_map is not None and (norm.pose_map.ndim != 2
                                          or len(norm.pose_map) != len(norm.mean)):
            raise ValueError("FeatureNormalizer.from_dict: pose_map must be (D, K)")
        if expected_dim is not None and norm.mean.shape[0] != expected_dim:
            raise ValueError(f"FeatureNormalizer.from_dict: stored for {norm.mean.shape[0]}-D "
                             f"features, the model expects {expected_dim}")
        return norm


def _pair_sq_median(X: np.ndarray) -> float:
    """Median squared Euclidean distance over the distinct pairs of rows of X."""
    return float(np.median(pdist(X, "sqeuclidean"))) if len(X) > 1 else 0.0

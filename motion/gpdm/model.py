"""The fitted GPDM with a shared latent space, apart from its objective and its training loop.

A ``GPDM`` holds the training latents X (N, d) (the concatenation of the training sequences in
the given order), ``seq_lengths``, the hyper-parameters, the offsets of the data, and the
Cholesky factors L and whitened targets beta = L^{-1} Y of its three GPs, precomputed once.
Predictions are batched over many latent points (particles) and may return float32 through a
frozen ``GPDMPredictor`` (``model.predictor(dtype=torch.float32)``; its triangular solves stay
float64, see there).

Decisions
---------
- Standardization of poses (and features): **mean only**. The observation GPs profile a scale
  w_k per output dimension (objective.py), so the fit and every prediction are invariant to a
  per-dimension rescaling of Y; only the zero-mean GP prior needs the offset. ``pose_mean``
  returns poses in the units given for training; ``feature_mean`` in the (already normalized)
  units of the training features.
- ``variance(x)``: the predictive variance of the observation GP at x without the noise,
  normalized by the signal variance, 1 - k_x^T (K + sigma^2 I)^{-1} k_x with k of unit
  amplitude; it lies in [0, 1] (0 on a training point when the noise is small, 1 far from the
  data). The GP is the feature GP when the model has features (it is the one that sees the
  image evidence), else the pose GP. The tracker uses it as Eq. 1's sigma^2 (with w_v = 0.5).
- ``dynamics_mean(x)`` = f_D(x), the mean next latent point (Wang et al. predict x_{t+1}, not a
  difference). ``dynamics_noise()`` is the dynamics GP's noise *standard deviation* sigma_D (latent
  units), for the tracker's diffusion scale; ``latent_spread()`` the per-dimension std of X.
- State: ``to_dict`` / ``from_dict``, a plain dict of tensors, numbers and strings; the file
  format (``torch.save`` of it, with a format name and version) is tools/io/gpdm_file.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from hulltrack.motion.gpdm.kernels import LinearKernel, RBFKernel, RBFLinearKernel, gram
from hulltrack.motion.gpdm.objective import HyperParams, dynamics_pairs

Tensor = torch.Tensor

def _scalar(v: float, dtype: torch.dtype, device: torch.device | str) -> Tensor:
    return torch.tensor(float(v), dtype=dtype, device=device)


@dataclass(frozen=True)
class GPDMPredictor:
    """Frozen predictor of a GPDM in one output dtype and device (float32 on the hot path).

    All methods take latent points x of shape (P, d) (torch or numpy) and are batched over P.
    Every GP predicts through its Cholesky factor L and beta = L^{-1} Y: the mean is
    (L^{-1} k_x)^T beta and the variance 1 - |L^{-1} k_x|^2. **Decided** (mixed precision):
    k_x and the triangular solve v = L^{-1} k_x, O(N^2 P), always run in float64, because a
    nearly interpolating GP (noise ratio ~1e-5) amplifies float32 rounding of k_x by cond(L)
    (measured: 4 % of the feature scale); the products v^T beta, O(N P D) and the dominant cost
    for 1152-D features, run in ``dtype``.
    """

    X: Tensor              # (N, d) observation GP inputs, float64
    dyn_in: Tensor         # (M, d) dynamics GP inputs, float64
    dyn_chol: Tensor       # (M, M) float64
    dyn_beta: Tensor       # (M, d) L_X^{-1} X_out, output dtype
    dyn_params: tuple[float, float, float]  # log a1, log l_D, log a3
    pose_log_lengthscale: float
    pose_chol: Tensor      # (N, N) float64
    pose_offset: Tensor    # (Dp,) output dtype
    pose_beta: Tensor      # (N, Dp) L_P^{-1} (Y^P - offset), output dtype
    feature_log_lengthscale: float | None = None
    feature_chol: Tensor | None = None
    feature_offset: Tensor | None = None  # (Dv,)
    feature_beta: Tensor | None = None    # (N, Dv)

    @property
    def dtype(self) -> torch.dtype:
        """The dtype of every returned tensor."""
        return self.pose_beta.dtype

    @property
    def device(self) -> torch.device:
        return self.X.device

    @property
    def has_features(self) -> bool:
        return self.feature_beta is not None

    def _x(self, x: Tensor | np.ndarray) -> Tensor:
        x = torch.as_tensor(x).to(dtype=torch.float64, device=self.device)
        if x.ndim != 2 or x.shape[1] != self.X.shape[1]:
            raise ValueError(f"latent points must have shape (P, {self.X.shape[1]}), got {tuple(x.shape)}")
        return x

    def _whitened(self, x: Tensor, log_lengthscale: float, chol: Tensor) -> Tensor:
        """(N, P) float64 L^{-1} k(X, x) of a unit-amplitude RBF observation GP."""
        kern = RBFKernel(_scalar(0.0, torch.float64, self.device),
                         _scalar(log_lengthscale, torch.float64, self.device))
        return torch.linalg.solve_triangular(chol, kern(self.X, x), upper=False)

    @staticmethod
    def _variance(v: Tensor) -> Tensor:
        return (1.0 - (v * v).sum(0)).clamp(0.0, 1.0)

    def dynamics_mean(self, x: Tensor | np.ndarray) -> Tensor:
        """(P, d) f_D(x): the mean of the next latent point (Sec. 3.1)."""
        x = self._x(x)
        a1, ld, a3 = (_scalar(v, torch.float64, self.device) for v in self.dyn_params)
        kern = RBFLinearKernel(RBFKernel(a1, ld), LinearKernel(a3))
        v = torch.linalg.solve_triangular(self.dyn_chol, kern(self.dyn_in, x), upper=False)
        return v.T.to(self.dtype) @ self.dyn_beta

    def variance(self, x: Tensor | np.ndarray) -> Tensor:
        """(P,) normalized predictive variance sigma^2(x) in [0, 1] (Eq. 1; see module doc)."""
        x = self._x(x)
        if self.has_features:
            v = self._whitened(x, self.feature_log_lengthscale, self.feature_chol)
        else:
            v = self._whitened(x, self.pose_log_lengthscale, self.pose_chol)
        return self._variance(v).to(self.dtype)

    def pose_mean(self, x: Tensor | np.ndarray) -> Tensor:
        """(P, Dp) f_O^P(x): mean pose, in the units of the training poses."""
        v = self._whitened(self._x(x), self.pose_log_lengthscale, self.pose_chol)
        return v.T.to(self.dtype) @ self.pose_beta + self.pose_offset

    def feature_mean(self, x: Tensor | np.ndarray) -> Tensor:
        """(P, Dv) f_O^V(x): mean feature, in the units of the training features."""
        return self.feature_mean_and_variance(x)[0]

    def feature_mean_and_variance(self, x: Tensor | np.ndarray) -> tuple[Tensor, Tensor]:
        """f_O^V(x) (P, Dv) and sigma^2(x) (P,) from one triangular solve (both terms of Eq. 1)."""
        if not self.has_features:
            raise ValueError("this GPDM was trained without features (pose-only model)")
        v = self._whitened(self._x(x), self.feature_log_lengthscale, self.feature_chol)
        mean = v.T.to(self.dtype) @ self.feature_beta + self.feature_offset
        return mean, self._variance(v).to(self.dtype)


class GPDM:
    """A fitted GPDM with a latent space shared by poses and (optionally) features.

    Build it with ``GPDM.build`` (from latents, hyper-parameters and training data: what
    ``fit_gpdm`` does) or ``GPDM.from_dict``. Attributes: ``X`` (N, d) float64 tensor,
    ``seq_lengths`` tuple, ``hyper`` dict of log hyper-parameters (objective.HyperParams
    names), ``settings`` and ``report`` (plain dicts from training).
    """

    def __init__(self, *, X: Tensor, seq_lengths: tuple[int, ...], hyper: dict[str, float],
                 pose_offset: Tensor, pose_beta: Tensor, pose_chol: Tensor,
                 dyn_beta: Tensor, dyn_chol: Tensor,
                 feature_offset: Tensor | None = None, feature_beta: Tensor | None = None,
                 feature_chol: Tensor | None = None,
                 settings: dict[str, Any] | None = None, report: dict[str, Any] | None = None):
        self.X = X.to(torch.float64)
        self.seq_lengths = tuple(int(t) for t in seq_lengths)
        if sum(self.seq_lengths) != self.X.shape[0]:
            raise ValueError(f"seq_lengths {self.seq_lengths} do not add up to N = {self.X.shape[0]}")
        self.hyper = {k: float(v) for k, v in hyper.items()}
        self.pose_offset = pose_offset
        self.pose_beta = pose_beta
        self.pose_chol = pose_chol
        self.dyn_beta = dyn_beta
        self.dyn_chol = dyn_chol
        self.feature_offset = feature_offset
        self.feature_beta = feature_beta
        self.feature_chol = feature_chol
        self.settings = dict(settings or {})
        self.report = dict(report or {})
        self._pred64: GPDMPredictor | None = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def build(cls, X: Tensor | np.ndarray, seq_lengths: tuple[int, ...] | list[int],
              hyper: HyperParams | dict[str, float], poses: Tensor | np.ndarray,
              features: Tensor | np.ndarray | None = None, jitter: float = 1e-8,
              settings: dict[str, Any] | None = None,
              report: dict[str, Any] | None = None) -> GPDM:
        """Precompute the Cholesky factors and betas of a GPDM from its latents and data.

        poses (N, Dp) and features (N, Dv) in training units (uncentred); hyper as
        ``HyperParams`` or its ``to_dict()``.
        """
        X = torch.as_tensor(X, dtype=torch.float64)
        hp = hyper if isinstance(hyper, HyperParams) else HyperParams.from_dict(hyper)
        lengths = tuple(int(t) for t in seq_lengths)
        Yp = torch.as_tensor(poses, dtype=torch.float64)
        if (features is not None) != hp.has_features:
            raise ValueError("features and feature hyper-parameters must be given together")

        def obs(Y: Tensor, log_l: Tensor, log_noise: Tensor) -> tuple[Tensor, Tensor, Tensor]:
            kern = RBFKernel(torch.zeros((), dtype=torch.float64), log_l)
            L = torch.linalg.cholesky(gram(kern, X, torch.exp(log_noise), jitter))
            offset = Y.mean(0)
            beta = torch.linalg.solve_triangular(L, Y - offset, upper=False)
            return offset, beta, L

        p_off, p_beta, p_chol = obs(Yp, hp.pose_log_lengthscale, hp.pose_log_noise)
        f_off = f_beta = f_chol = None
        if features is not None:
            Yv = torch.as_tensor(features, dtype=torch.float64)
            f_off, f_beta, f_chol = obs(Yv, hp.feature_log_lengthscale, hp.feature_log_noise)
        i_in, i_out = dynamics_pairs(lengths)
        kern = RBFLinearKernel.from_logs(hp.dyn_log_rbf_variance, hp.dyn_log_lengthscale,
                                         hp.dyn_log_linear_variance)
        d_chol = torch.linalg.cholesky(gram(kern, X[i_in], torch.exp(hp.dyn_log_noise), jitter))
        d_beta = torch.linalg.solve_triangular(d_chol, X[i_out], upper=False)
        return cls(X=X.detach().clone(), seq_lengths=lengths, hyper=hp.to_dict(),
                   pose_offset=p_off, pose_beta=p_beta, pose_chol=p_chol,
                   dyn_beta=d_beta, dyn_chol=d_chol, feature_offset=f_off,
                   feature_beta=f_beta, feature_chol=f_chol, settings=settings, report=report)

    # ------------------------------------------------------------------ properties
    @property
    def n_frames(self) -> int:
        return int(self.X.shape[0])

    @property
    def latent_dim(self) -> int:
        return int(self.X.shape[1])

    @property
    def has_features(self) -> bool:
        return self.feature_beta is not None

    @property
    def pose_dim(self) -> int:
        return int(self.pose_offset.shape[0])

    @property
    def feature_dim(self) -> int | None:
        return None if self.feature_offset is None else int(self.feature_offset.shape[0])

    @property
    def dynamics_inputs(self) -> Tensor:
        """(M, d) the X_in of the dynamics GP (every frame but each sequence's last)."""
        return self.X[dynamics_pairs(self.seq_lengths)[0]]

    # ------------------------------------------------------------------ prediction
    def predictor(self, dtype: torch.dtype = torch.float32,
                  device: torch.device | str = "cpu") -> GPDMPredictor:
        """A frozen predictor on ``device`` returning ``dtype`` (solves stay float64)."""
        def c(t: Tensor | None, dt: torch.dtype = dtype) -> Tensor | None:
            return None if t is None else t.detach().to(dtype=dt, device=device)

        f64 = torch.float64  # inputs and factors of the solves (see GPDMPredictor)
        h = self.hyper
        return GPDMPredictor(
            X=c(self.X, f64), dyn_in=c(self.dynamics_inputs, f64), dyn_chol=c(self.dyn_chol, f64),
            dyn_beta=c(self.dyn_beta),
            dyn_params=(h["dyn_log_rbf_variance"], h["dyn_log_lengthscale"],
                        h["dyn_log_linear_variance"]),
            pose_log_lengthscale=h["pose_log_lengthscale"], pose_chol=c(self.pose_chol, f64),
            pose_offset=c(self.pose_offset), pose_beta=c(self.pose_beta),
            feature_log_lengthscale=h.get("feature_log_lengthscale"),
            feature_chol=c(self.feature_chol, f64), feature_offset=c(self.feature_offset),
            feature_beta=c(self.feature_beta))

    def _p64(self) -> GPDMPredictor:
        if self._pred64 is None:
            self._pred64 = self.predictor(torch.float64, "cpu")
        return self._pred64

    def dynamics_mean(self, x: Tensor | np.ndarray) -> Tensor:
        """(P, d) f_D(x) in float64 (see ``GPDMPredictor.dynamics_mean``)."""
        return self._p64().dynamics_mean(x)

    def variance(self, x: Tensor | np.ndarray) -> Tensor:
        """(P,) normalized observation predictive variance in [0, 1], float64."""
        return self._p64().variance(x)

    def feature_mean(self, x: Tensor | np.ndarray) -> Tensor:
        """(P, Dv) f_O^V(x), float64; ValueError for a pose-only model."""
        return self._p64().feature_mean(x)

    def pose_mean(self, x: Tensor | np.ndarray) -> Tensor:
        """(P, Dp) f_O^P(x), float64, in the units of the training poses."""
        return self._p64().pose_mean(x)

    def feature_mean_and_variance(self, x: Tensor | np.ndarray) -> tuple[Tensor, Tensor]:
        """(f_O^V(x), sigma^2(x)) in float64 from one solve; ValueError for a pose-only model."""
        return self._p64().feature_mean_and_variance(x)

    def training_poses(self) -> Tensor:
        """(N, Dp) float64: the poses the model was trained on, exactly (L beta + offset, since
        ``build`` stores beta = L^{-1} (Y - offset)); a bank file keeps no other copy."""
        return self.pose_chol @ self.pose_beta + self.pose_offset

    def dynamics_noise(self) -> float:
        """Standard deviation sigma_D of the dynamics GP noise, in latent units."""
        return math.exp(0.5 * self.hyper["dyn_log_noise"])

    def latent_spread(self) -> Tensor:
        """(d,) per-dimension standard deviation of the training latents X."""
        return self.X.std(0, unbiased=False)

    # ------------------------------------------------------------------ state
    _STATE = ("X", "seq_lengths", "hyper", "pose_offset", "pose_beta", "pose_chol",
              "dyn_beta", "dyn_chol", "feature_offset", "feature_beta", "feature_chol",
              "settings", "report")

    def to_dict(self) -> dict[str, Any]:
        """The model's state: tensors, numbers, strings, lists and dicts of them (what
        ``torch.load(weights_only=True)`` reads back; tools/io/gpdm_file.py writes it)."""
        return {
            "X": self.X, "seq_lengths": list(self.seq_lengths), "hyper": dict(self.hyper),
            "pose_offset": self.pose_offset, "pose_beta": self.pose_beta,
            "pose_chol": self.pose_chol, "dyn_beta": self.dyn_beta, "dyn_chol": self.dyn_chol,
            "feature_offset": self.feature_offset, "feature_beta": self.feature_beta,
            "feature_chol": self.feature_chol,
            "settings": _plain(self.settings), "report": _plain(self.report),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GPDM:
        """The GPDM of ``to_dict`` (no factor is recomputed); KeyError names the missing keys."""
        missing = [k for k in cls._STATE if k not in d]
        if missing:
            raise KeyError(f"GPDM state lacks {missing}")
        return cls(**{k: d[k] for k in cls._STATE})

    def __repr__(self) -> str:
        return (f"GPDM(N={self.n_frames}, d={self.latent_dim}, sequences={len(self.seq_lengths)}, "
                f"pose_dim={self.pose_dim}, feature_dim={self.feature_dim})")


def _plain(obj: Any) -> Any:
    """Settings/report values as plain Python types that torch.load(weights_only=True) reads."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Tensor):
        return obj.detach().cpu()
    return obj

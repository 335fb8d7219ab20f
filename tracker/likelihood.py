"""The particle likelihood of Eq. 1, in log space, batched over particles.

    c_{t,i} = exp( - w_v sigma^2(p_{t,i})  -  w_o || f_O^V(p_{t,i}) - f_t ||^2 )

with w_v = w_o = 0.5 (Sec. 6). Features are in the bank's normalized units (decided in
motion/bank.py: ``ModelBank.normalize``); with raw 1152-D descriptors every c underflows, so
the tracker never leaves log space: ``log_likelihood`` returns log c, and
``normalize_log_weights`` turns log c into normalized weights by log-sum-exp.

``ModelLikelihood`` evaluates Eq. 1 for the particles of one GPDM. With the frozen
``motion.gpdm.GPDMPredictor`` (mean v^T beta + offset, variance 1 - |v|^2, v = L^{-1} k(X, x))
it never forms the (P, F) predicted features: with the thin SVD beta = U S V^T (rank r <= N,
computed once) and g = V^T (f - offset) (once per frame),

    || v^T beta + offset - f ||^2 = || v^T U S - g ||^2 + ( |f - offset|^2 - |g|^2 ),

exactly (the second term is the part of f outside the model's feature span, the same for all
the model's particles). Per particle this costs N r instead of N F (F = 1152, N ~ 100s), and
the one triangular solve serves both terms. Any other predictor falls back to
``feature_mean_and_variance`` / ``feature_mean`` + ``variance``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

__all__ = [
    "W_O",
    "W_V",
    "FixedPointLikelihood",
    "ModelLikelihood",
    "log_likelihood",
    "log_sum_exp",
    "normalize_log_weights",
    "observation_ok",
    "sliced_scores",
]

W_V = 0.5
W_O = 0.5


def log_likelihood(
    variance: torch.Tensor | np.ndarray,
    feature_pred: torch.Tensor | np.ndarray,
    feature_obs: torch.Tensor | np.ndarray,
    w_v: float = W_V,
    w_o: float = W_O,
) -> torch.Tensor:
    """Eq. 1 in log space: ``log c = -w_v sigma^2 - w_o ||f_pred - f_obs||^2``.

    Parameters
    ----------
    variance : (P,) predictive variance sigma^2 of each particle in its model.
    feature_pred : (P, F) predicted features f_O^V(p) (normalized units).
    feature_obs : (F,) observed feature f_t (normalized units).
    w_v, w_o : the weights of Eq. 1 (0.5 and 0.5 in the paper).

    Returns
    -------
    (P,) torch tensor of log c, in the dtype of ``feature_pred``. A particle whose prediction
    is non-finite gets -inf (it can never be resampled), never NaN.
    """
    fp = torch.as_tensor(feature_pred)
    if fp.ndim != 2:
        raise ValueError(f"feature_pred must be (P, F), got {tuple(fp.shape)}")
    fo = torch.as_tensor(feature_obs, dtype=fp.dtype)
    if fo.shape != fp.shape[1:]:
        raise ValueError(f"feature_obs must be ({fp.shape[1]},), got {tuple(fo.shape)}")
    var = torch.as_tensor(variance, dtype=fp.dtype).reshape(-1)
    if var.shape[0] != fp.shape[0]:
        raise ValueError(f"{var.shape[0]} variances for {fp.shape[0]} particles")
    # the direct difference, not |a|^2 - 2ab + |b|^2: no cancellation in float32
    d2 = (fp - fo).square().sum(dim=1)
    logc = -w_v * var - w_o * d2
    return torch.where(torch.isfinite(logc), logc, torch.full_like(logc, -torch.inf))


def log_sum_exp(logc: np.ndarray) -> float:
    """log sum exp(logc); NaN entries count as -inf; -inf when nothing is left (or empty)."""
    return normalize_log_weights(logc)[1]


def sliced_scores(models: Sequence[Any], bounds: np.ndarray, x: torch.Tensor,
                  score: Callable[[Any, torch.Tensor], np.ndarray],
                  width: int | None = None) -> np.ndarray:
    """Step 3 over a bank: ``score(model, particles)`` of each model on its slice
    ``bounds[k]:bounds[k + 1]`` of the particles ``x``, stitched in particle order: (P,) or
    (P, width). -inf (never NaN) for a particle at a non-finite place or with a non-finite
    prediction, so that it can never be chosen."""
    out = np.full((len(x),) if width is None else (len(x), width), -np.inf)
    for k, m in enumerate(models):
        lo, hi = bounds[k], bounds[k + 1]
        if hi > lo:
            out[lo:hi] = score(m, x[lo:hi])
    out[~torch.isfinite(x).all(dim=1).cpu().numpy()] = -np.inf
    out[np.isnan(out)] = -np.inf
    return out


def normalize_log_weights(logc: np.ndarray) -> tuple[np.ndarray | None, float]:
    """Normalized weights from log likelihoods by log-sum-exp.

    Parameters
    ----------
    logc : (P,) log c; -inf entries get weight 0; NaN entries are treated as -inf.

    Returns
    -------
    W : (P,) float64 weights summing to one, or None when every weight vanishes (all -inf /
        NaN: the caller re-spreads).
    log_total : log sum_i c_i (-inf when W is None).
    """
    logc = np.asarray(logc, dtype=np.float64).reshape(-1)
    logc = np.where(np.isnan(logc) | (logc == np.inf), -np.inf, logc)
    m = logc.max(initial=-np.inf)
    if not np.isfinite(m):
        return None, -np.inf
    e = np.exp(logc - m)
    s = e.sum()
    return e / s, float(m + np.log(s))


def observation_ok(feature: np.ndarray) -> bool:
    """False for a frame without an observation: any non-finite value, or all zeros (an empty
    hull / an occluded silhouette gives a zero descriptor)."""
    f = np.asarray(feature)
    return bool(f.size > 0 and np.all(np.isfinite(f)) and np.any(f != 0))


_FUSED_FIELDS = ("X", "feature_chol", "feature_beta", "feature_offset", "feature_log_lengthscale")


class ModelLikelihood:
    """Eq. 1 for the particles of one model, batched (see the module docstring).

    Parameters
    ----------
    predictor : a frozen GPDM predictor (``GPDM.predictor(dtype)``) or anything with
        ``feature_mean`` and ``variance``.
    dtype, device : of the particle batches.
    rank_tol : singular values of beta below ``rank_tol`` x the largest are dropped (their
        contribution to the distance is below ~rank_tol^2 of the feature scale).
    """

    def __init__(self, predictor: Any, dtype: torch.dtype = torch.float32,
                 device: torch.device | str = "cpu", rank_tol: float = 1e-6) -> None:
        self.pred = predictor
        self.dtype = dtype
        self.device = torch.device(device)
        self.fused = all(getattr(predictor, a, None) is not None for a in _FUSED_FIELDS)
        self._f_key: tuple | None = None
        if not self.fused:
            return
        beta = torch.as_tensor(predictor.feature_beta).to(torch.float64).cpu()
        U, S, Vt = torch.linalg.svd(beta, full_matrices=False)
        keep = S > rank_tol * S[0] if S.numel() else S > 0
        self.rank = int(keep.sum())
        self.B = (U[:, keep] * S[keep]).to(dtype=dtype, device=self.device)  # (N, r)
        self.Vt = Vt[keep].numpy()  # (r, F) float64
        self.offset = torch.as_tensor(predictor.feature_offset).double().cpu().numpy()
        self.X = torch.as_tensor(predictor.X).to(dtype=dtype, device=self.device)
        self.L = torch.as_tensor(predictor.feature_chol).to(dtype=dtype, device=self.device)
        self.neg_half_inv_l2 = -0.5 * float(np.exp(-2.0 * float(predictor.feature_log_lengthscale)))

    @property
    def feature_dim(self) -> int:
        if self.fused:
            return int(self.offset.shape[0])
        x = torch.zeros(1, _latent_dim(self.pred), dtype=self.dtype, device=self.device)
        return int(torch.as_tensor(self.pred.feature_mean(x)).shape[1])

    def _frame(self, f: np.ndarray) -> tuple[torch.Tensor, Any]:
        """g = V^T (f - offset) and the out-of-span part: (r,), float for one feature (F,);
        (S, r), (S,) float64 array for candidates (S, F)."""
        key = (id(f), f.shape)
        if self._f_key != key:
            r = np.asarray(f, dtype=np.float64) - self.offset
            g = r @ self.Vt.T
            self._g = torch.as_tensor(g, dtype=self.dtype, device=self.device)
            if r.ndim == 1:
                self._c_perp = max(float(r @ r - g @ g), 0.0)
            else:
                self._c_perp = np.maximum((r * r).sum(1) - (g * g).sum(1), 0.0)
            self._f_key, self._f_ref = key, f  # keep f alive so its id stays unique
        return self._g, self._c_perp

    def mean_and_variance(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """f_O^V(x) (P, F) and sigma^2(x) (P,) (for tests and logging; not the hot path)."""
        p = self.pred
        if hasattr(p, "feature_mean_and_variance"):
            mean, var = p.feature_mean_and_variance(x)
        else:
            mean, var = p.feature_mean(x), p.variance(x)
        return (torch.as_tensor(mean).to(self.dtype),
                torch.as_tensor(var).to(self.dtype).reshape(-1))

    def log_c(self, x: torch.Tensor, f: np.ndarray, w_v: float = W_V,
              w_o: float = W_O) -> np.ndarray:
        """(P,) float64 log c of Eq. 1 for latent points x (P, d) of this model.

        ``f`` (F,) is the observed feature in normalized units; pass the same array object
        for every model of a frame (its projection is computed once and cached). ``f`` (S, F)
        holds S candidate observations of one frame (the hull turned by S headings,
        ``descriptors.volume.azimuth_shifts``): each particle takes its best one.
        """
        logc = self.scores(*self.project(x), f, w_v, w_o)
        return logc.max(axis=1) if np.ndim(f) == 2 else logc

    def log_c_differentiable(self, x: torch.Tensor, f: np.ndarray, w_v: float = W_V,
                             w_o: float = W_O) -> torch.Tensor:
        """(P,) log c of Eq. 1 as a torch tensor that carries gradients to ``x`` (the fused
        form only: callers check ``self.fused`` first). For step 4's local refinement
        (``tracker.refine``); the filter's own weights use ``log_c``."""
        if not self.fused:
            raise ValueError("a differentiable Eq. 1 needs the fused GPDM predictor")
        g, c_perp = self._frame(f)
        proj, var = self.project(x)
        d2 = (proj - g).square().sum(1)
        return -w_v * var - w_o * (d2 + c_perp)

    def log_c_candidates(self, x: torch.Tensor, f: np.ndarray, w_v: float = W_V,
                         w_o: float = W_O) -> np.ndarray:
        """(P, S) float64 log c of Eq. 1 of every particle for each of S candidate
        observations ``f`` (S, F) of one frame (normalized units); -inf where non-finite.
        One kernel and one triangular solve serve all S candidates."""
        return self.scores(*self.project(x), f, w_v, w_o)

    def project(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """What Eq. 1 needs of latent points x (P, d), whatever the frame: the fused form's
        v^T U S (P, r) or the fallback's predicted features (P, F), and sigma^2 (P,)."""
        if not self.fused:
            return self.mean_and_variance(x)
        v, var = self._solve(x)
        return v.T @ self.B, var

    def scores(self, proj: torch.Tensor, var: torch.Tensor, f: np.ndarray, w_v: float = W_V,
               w_o: float = W_O) -> np.ndarray:
        """Eq. 1 from ``project``'s (proj, var) for one frame f (F,): (P,), or for S candidate
        observations f (S, F): (P, S); float64, -inf where non-finite."""
        f = np.asarray(f)
        if not self.fused:
            fo = torch.as_tensor(f, dtype=proj.dtype, device=proj.device)
            if f.ndim == 1:
                return log_likelihood(var, proj, fo, w_v, w_o).double().cpu().numpy()
            g, c_perp = fo, np.zeros(len(f))
        else:
            g, c_perp = self._frame(f)
        if f.ndim == 1:
            d2 = (proj - g).square().sum(1)
            logc = (-w_v * var - w_o * d2).double().cpu().numpy() - w_o * c_perp
        else:
            d2 = torch.cdist(proj, g).square()  # (P, S)
            logc = ((-w_v * var[:, None] - w_o * d2).double().cpu().numpy()
                    - w_o * c_perp[None, :])
        return np.where(np.isfinite(logc), logc, -np.inf)

    def at_points(self, x: torch.Tensor) -> FixedPointLikelihood:
        """Eq. 1 at fixed latent points ``x`` (N, d) of this model, for any frame: the kernel
        and the triangular solve are done once here (``FixedPointLikelihood``)."""
        return FixedPointLikelihood(self, x)

    def _solve(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """v = L^{-1} k(X, x) (N, P) and the variance 1 - |v|^2 (P,) of the fused form."""
        x = x.to(dtype=self.dtype)
        n1 = (self.X * self.X).sum(1)
        n2 = (x * x).sum(1)
        sq = torch.addmm(n1[:, None] + n2[None, :], self.X, x.T, beta=1.0, alpha=-2.0)
        k = torch.exp(sq.clamp_min(0.0) * self.neg_half_inv_l2)  # (N, P) unit-amplitude RBF
        v = torch.linalg.solve_triangular(self.L, k, upper=False)
        return v, (1.0 - (v * v).sum(0)).clamp(0.0, 1.0)


class FixedPointLikelihood:
    """Eq. 1 at N fixed latent points of one model (``ModelLikelihood.at_points``).

    The points' projections v^T U S (N, r) and variances (N,) are computed once, so a frame
    costs N r (a frame's g is cached by the model, as for ``ModelLikelihood.log_c``); for the
    evidence jumps of step 2 (``tracker.state_space.BankStateSpace.evidence_jumps``), which
    score every training latent of every model on every frame.
    """

    def __init__(self, obs: ModelLikelihood, x: torch.Tensor) -> None:
        self.obs = obs
        self.proj, self.var = obs.project(torch.as_tensor(x).to(dtype=obs.dtype,
                                                                device=obs.device))

    def log_c(self, f: np.ndarray, w_v: float = W_V, w_o: float = W_O) -> np.ndarray:
        """(N,) float64 log c of Eq. 1 at the points for the frame ``f`` (F,), or its best
        over S candidate observations ``f`` (S, F) (as ``ModelLikelihood.log_c``)."""
        logc = self.obs.scores(self.proj, self.var, f, w_v, w_o)
        return logc.max(axis=1) if np.ndim(f) == 2 else logc


def _latent_dim(pred: Any) -> int:
    X = getattr(pred, "X", None)
    if X is None:
        raise ValueError("predictor has no training latents X to infer the latent dimension")
    return int(np.shape(X)[1])

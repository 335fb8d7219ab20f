"""The negative log posterior of the GPDM with a shared latent space (Sec. 3.1, 3.2).

    E(X, theta) = -log p(Y^P | X) - lambda_V log p(Y^V | X)
                  - lambda_D log p(X_{2:N} | X_{1:N-1}) - sum_s log p(x_1^s)
                  - log p(theta) [+ the optional M2 pair term]

Observation GPs (Wang et al. 2008, Eq. 4-5). Each space (poses Y^P, features Y^V) has its own
GP on the shared latent X, with the kernel k_Y(x, x') = exp(-|x - x'|^2 / (2 l^2)) + sigma^2
delta and a scale w_k per output dimension: column k of Y is y_k ~ N(0, K_Y / w_k^2). **Decided**:
W is profiled out in closed form, w_k^2 = N / q_k with q_k = y_k^T K_Y^{-1} y_k, which gives

    -log p(Y | X, W*) = D/2 log|K_Y| + N/2 sum_k log q_k + N D / 2 (1 + log 2 pi - log N).

The RBF amplitude is fixed to 1 because W absorbs it (scaling K_Y and W^2 together leaves p
unchanged); with W profiled, the trap of scaling W and the noise together without limit
(DESIGN.md) cannot occur, and the objective is invariant to any per-dimension rescaling of Y
(up to a constant). Constant output dimensions (q_k = 0) must be removed by the caller. The
cost is one triangular solve with D right-hand sides, O(N^2 D), per evaluation.

Weighting of the two spaces. **Decided**: the feature term is multiplied by ``lambda_v``; the
training loop sets lambda_V = feature_weight * D_P / D_V (``GPDMConfig.feature_weight``, 1 by
default), so that the 1152 feature dimensions together weigh as much as the 51 pose
dimensions. ``effective_dims`` = D_P + lambda_V D_V is the observation dimension that the
balanced GPDM (Urtasun et al. 2006; Wang et al. 2008, Sec. 4.2) uses: the dynamics term is
multiplied by lambda_D = effective_dims / d when ``balanced`` (else 1).

Dynamics GP (Wang et al. Eq. 9-10): one GP over all pairs (x_t, x_{t+1}) within each training
sequence (no pair across a clip boundary), kernel a1 exp(-|x - x'|^2 / (2 l_D^2)) + a3 x^T x' +
sigma_D^2 delta, the same d outputs sharing it:

    -log p(X_out | X_in) = d/2 log|K_X| + 1/2 tr(K_X^{-1} X_out X_out^T) + M d / 2 log 2 pi.

Each sequence's first point has the prior x_1 ~ N(0, s_1^2 I).

Hyper-priors: the usual p(theta) ∝ prod 1/theta (Wang et al. Eq. 12) on the parameters in Wang's
form (inverse squared length scales, noise precisions, a1, a3), i.e.
-log p(theta) = sum of their logs. Because this improper prior and the data terms are unbounded
as parameters go to 0 or infinity, the training loop keeps every log hyper-parameter in a box
(``Box``); with that box the whole objective is bounded below (every term is continuous on a
compact hyper-parameter set, the log-determinants are bounded below by the noise floors, the
quadratic forms are >= 0, and q_k >= |y_k|^2 / lambda_max(K_Y) > 0).

Optional M2 term (Urtasun et al. 2007, topologically constrained): given index pairs (K, 2) of
samples that should be close, + pair_weight / 2 * sum ||x_a - x_b||^2 (pair_weight = 1/s^2).

All linear algebra uses Cholesky factors (``torch.linalg.cholesky``, ``solve_triangular``); no
explicit inverse is ever formed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from hulltrack.motion.gpdm.kernels import (
    RBFKernel,
    RBFLinearKernel,
    add_diagonal,
    squared_distances,
)

Tensor = torch.Tensor

# Names of the log hyper-parameters, in vector order. Observation GPs: log length scale and log
# noise variance (the RBF amplitude is 1, see above). Dynamics: log a1, log l_D, log a3,
# log sigma_D^2.
POSE_NAMES = ("pose_log_lengthscale", "pose_log_noise")
FEATURE_NAMES = ("feature_log_lengthscale", "feature_log_noise")
DYNAMICS_NAMES = ("dyn_log_rbf_variance", "dyn_log_lengthscale", "dyn_log_linear_variance",
                  "dyn_log_noise")

# Box on every log hyper-parameter (natural log), for a latent space of rms 1 (the training
# loop fixes that scale). Noise floors are relative to the unit RBF amplitude (observation) and
# to the unit latent scale (dynamics). **Decided**: the dynamics noise variance floor is 1e-3
# (std ~0.03, ~5% of a walking step in a latent space of rms 1). MAP learning always drives
# sigma_D to whatever floor it is given (X can be made ever more predictable); on CMU 35_01 a
# floor of 1e-6 gave mean roll-outs that stall on a fixed point after ~50 frames, 1e-3 a
# cleaner gait loop and roll-outs that keep walking.
DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    "log_lengthscale": (math.log(1e-2), math.log(1e2)),
    "log_noise": (math.log(1e-5), math.log(1e2)),
    "dyn_log_rbf_variance": (math.log(1e-4), math.log(1e3)),
    "dyn_log_lengthscale": (math.log(1e-2), math.log(1e2)),
    "dyn_log_linear_variance": (math.log(1e-4), math.log(1e3)),
    "dyn_log_noise": (math.log(1e-3), math.log(1e1)),
}


def _bound_key(name: str) -> str:
    if name.startswith("dyn_"):
        return name
    return name.split("_", 1)[1]  # pose_log_noise -> log_noise


@dataclass(frozen=True)
class HyperParams:
    """Log hyper-parameters of the three GPs (scalar tensors); feature ones None if no features."""

    pose_log_lengthscale: Tensor
    pose_log_noise: Tensor
    dyn_log_rbf_variance: Tensor
    dyn_log_lengthscale: Tensor
    dyn_log_linear_variance: Tensor
    dyn_log_noise: Tensor
    feature_log_lengthscale: Tensor | None = None
    feature_log_noise: Tensor | None = None

    @property
    def has_features(self) -> bool:
        return self.feature_log_lengthscale is not None

    @staticmethod
    def names(has_features: bool) -> tuple[str, ...]:
        return POSE_NAMES + (FEATURE_NAMES if has_features else ()) + DYNAMICS_NAMES

    def to_vector(self) -> Tensor:
        return torch.stack([getattr(self, n) for n in self.names(self.has_features)])

    @classmethod
    def from_vector(cls, v: Tensor, has_features: bool) -> HyperParams:
        names = cls.names(has_features)
        if v.shape != (len(names),):
            raise ValueError(f"hyper-parameter vector must have shape ({len(names)},), got {tuple(v.shape)}")
        return cls(**{n: v[i] for i, n in enumerate(names)})

    @classmethod
    def from_dict(cls, d: dict[str, float]) -> HyperParams:
        has_f = d.get("feature_log_lengthscale") is not None
        return cls(**{n: torch.tensor(float(d[n]), dtype=torch.float64)
                      for n in cls.names(has_f)})

    def to_dict(self) -> dict[str, float]:
        return {n: float(getattr(self, n)) for n in self.names(self.has_features)}

    @classmethod
    def initial(cls, has_features: bool, lengthscale: float = 1.0, noise: float = 1e-2,
                dyn_rbf_variance: float = 1.0, dyn_lengthscale: float = 1.0,
                dyn_linear_variance: float = 1.0, dyn_noise: float = 1e-2) -> HyperParams:
        t = lambda x: torch.tensor(math.log(x), dtype=torch.float64)
        kw = {"pose_log_lengthscale": t(lengthscale), "pose_log_noise": t(noise),
              "dyn_log_rbf_variance": t(dyn_rbf_variance),
              "dyn_log_lengthscale": t(dyn_lengthscale),
              "dyn_log_linear_variance": t(dyn_linear_variance), "dyn_log_noise": t(dyn_noise)}
        if has_features:
            kw.update(feature_log_lengthscale=t(lengthscale), feature_log_noise=t(noise))
        return cls(**kw)


@dataclass(frozen=True)
class Box:
    """Smooth box on the log hyper-parameters: log theta = lo + (hi - lo) * sigmoid(raw).

    The training loop optimizes the unconstrained ``raw``; this keeps the MAP objective bounded
    below (see the module docstring).
    """

    lo: Tensor
    hi: Tensor

    @classmethod
    def for_names(cls, names: tuple[str, ...], bounds: dict[str, tuple[float, float]] | None = None
                  ) -> Box:
        b = dict(DEFAULT_BOUNDS, **(bounds or {}))
        lo = torch.tensor([b[_bound_key(n)][0] for n in names], dtype=torch.float64)
        hi = torch.tensor([b[_bound_key(n)][1] for n in names], dtype=torch.float64)
        if not torch.all(hi > lo):
            raise ValueError("hyper-parameter bounds must have hi > lo")
        return cls(lo, hi)

    def constrain(self, raw: Tensor) -> Tensor:
        return self.lo + (self.hi - self.lo) * torch.sigmoid(raw)

    def unconstrain(self, log_values: Tensor) -> Tensor:
        span = self.hi - self.lo
        # keep the initial point strictly inside, where the sigmoid still has a gradient
        u = ((log_values - self.lo) / span).clamp(1e-4, 1 - 1e-4)
        return torch.log(u) - torch.log1p(-u)


@dataclass(frozen=True)
class GPDMData:
    """Training data prepared for the objective.

    Attributes
    ----------
    Yp : (N, Dp) centred pose columns (constant columns removed).
    Yv : (N, Dv) centred feature columns, or None.
    seq_lengths : lengths of the training sequences, in order; sum = N.
    in_idx, out_idx : (M,) indices of the dynamics pairs (x_t, x_{t+1}) within sequences.
    first_idx : (S,) index of each sequence's first frame.
    feature_basis : None, or (U, C): the feature term sees the columns U C, each column's
        projection onto the orthonormal basis U (N, r), C (r, Dv) (``GPDMConfig.
        feature_rank``, ``projected_observation_nll``).
    """

    Yp: Tensor
    Yv: Tensor | None
    seq_lengths: tuple[int, ...]
    in_idx: Tensor = field(repr=False)
    out_idx: Tensor = field(repr=False)
    first_idx: Tensor = field(repr=False)
    feature_basis: tuple[Tensor, Tensor] | None = field(default=None, repr=False)

    @classmethod
    def create(cls, Yp: Tensor | np.ndarray, Yv: Tensor | np.ndarray | None,
               seq_lengths: tuple[int, ...] | list[int],
               feature_basis: tuple[np.ndarray, np.ndarray] | None = None) -> GPDMData:
        Yp = torch.as_tensor(Yp, dtype=torch.float64)
        Yv = None if Yv is None else torch.as_tensor(Yv, dtype=torch.float64)
        lengths = tuple(int(t) for t in seq_lengths)
        if any(t < 1 for t in lengths):
            raise ValueError(f"every sequence needs at least one frame, got lengths {lengths}")
        n = sum(lengths)
        if Yp.ndim != 2 or Yp.shape[0] != n:
            raise ValueError(f"poses: expected ({n}, Dp) for sequences {lengths}, got {tuple(Yp.shape)}")
        if Yv is not None and (Yv.ndim != 2 or Yv.shape[0] != n):
            raise ValueError(f"features: expected ({n}, Dv), got {tuple(Yv.shape)}")
        in_idx, out_idx = dynamics_pairs(lengths)
        if in_idx.numel() == 0:
            raise ValueError(f"no dynamics pair: every sequence has one frame ({lengths})")
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        basis = None
        if feature_basis is not None:
            U, C = (torch.as_tensor(a, dtype=torch.float64) for a in feature_basis)
            if Yv is None or U.shape[0] != n or C.shape != (U.shape[1], Yv.shape[1]):
                raise ValueError(f"feature_basis: expected ({n}, r) and (r, Dv), got "
                                 f"{tuple(U.shape)} and {tuple(C.shape)}")
            basis = (U, C)
        return cls(Yp, Yv, lengths, in_idx, out_idx, torch.from_numpy(starts), basis)

    @property
    def n(self) -> int:
        return int(self.Yp.shape[0])


def dynamics_pairs(seq_lengths: tuple[int, ...] | list[int]) -> tuple[Tensor, Tensor]:
    """Indices (t, t+1) of consecutive frames inside each sequence, none across a boundary."""
    ends = np.cumsum(seq_lengths)
    starts = ends - np.asarray(seq_lengths)
    idx = [np.arange(s, e - 1) for s, e in zip(starts, ends)]
    i = np.concatenate(idx).astype(np.int64) if idx else np.zeros(0, np.int64)
    return torch.from_numpy(i), torch.from_numpy(i + 1)


@dataclass(frozen=True)
class ObjectiveSettings:
    """Weights of the terms of the objective.

    lambda_v : multiplier of -log p(Y^V | X) (the training loop's rule: feature_weight * Dp/Dv).
    balanced : multiply the dynamics term by effective_dims / d (balanced GPDM).
    x1_std : standard deviation s_1 of the prior on each sequence's first latent point.
    pairs : (K, 2) int64 indices of samples pulled together (M2), or None.
    pair_weight : 1 / s^2 of the pair term.
    jitter : added to every kernel diagonal before the Cholesky factorization.
    """

    lambda_v: float = 1.0
    balanced: bool = True
    x1_std: float = 1.0
    pairs: Tensor | None = None
    pair_weight: float = 0.0
    jitter: float = 1e-8

    def dynamics_weight(self, data: GPDMData, latent_dim: int) -> float:
        if not self.balanced:
            return 1.0
        return effective_dims(data, self.lambda_v) / latent_dim


def effective_dims(data: GPDMData, lambda_v: float) -> float:
    """D_P + lambda_V * D_V: the weighted observation dimension (for the balanced GPDM)."""
    d = float(data.Yp.shape[1])
    if data.Yv is not None:
        d += lambda_v * float(data.Yv.shape[1])
    return d


def _kernel_gradient(L: Tensor, Zs: Tensor, a: float, b: float) -> tuple[Tensor, Tensor | None]:
    """G = 1/2 (a K^{-1} - b L^{-T} Zs Zs^T L^{-1}), symmetrized, for K = L L^T; and W = L^{-T} Zs.

    The gradient dF/dK of F = a/2 log|K| + (terms in Z = L^{-1} Y) whose dF/dZ pulls back to
    -b/2 L^{-T} Zs Zs^T L^{-1}. Two exact routes, chosen by their flop counts (N = rows, D =
    columns of Zs):

    - D < 4N/3: W = L^{-T} Zs (N^2 D) and K^{-1} = ``cholesky_inverse(L)`` (~2N^3/3), then
      a K^{-1} - b W W^T (2 N^2 D). Measured (one thread) 2-2.7x faster than the other route
      for the 51 pose columns and the 6 latent columns of the dynamics.
    - else: M = a I - b Zs Zs^T (2 N^2 D) and two triangular solves L^{-T} M L^{-1} (2 N^3),
      no N^2 D solve: cheaper for D = 1152 features on a few hundred samples.

    W is returned by the first route only (None otherwise); the dynamics needs it for
    dF/dX_out.
    """
    n, dim = Zs.shape
    if 3 * dim < 4 * n:
        W = torch.linalg.solve_triangular(L.T, Zs, upper=True)
        G = torch.cholesky_inverse(L)
        G.mul_(a).sub_(b * (W @ W.T))
        return 0.25 * (G + G.T), W
    M = -b * (Zs @ Zs.T)
    M.diagonal().add_(a)
    A = torch.linalg.solve_triangular(L.T, M, upper=True)        # L^{-T} M
    G = torch.linalg.solve_triangular(L.T, A.T, upper=True)      # L^{-T} (L^{-T} M)^T
    return 0.25 * (G + G.T), None                                 # 1/2, symmetrized


class _ProfiledNLL(torch.autograd.Function):
    """F(K) = D/2 log|K| + N/2 sum_k log(y_k^T K^{-1} y_k), with a hand-written gradient.

    dF/dK = 1/2 L^{-T} (D I - N Zs Zs^T) L^{-1}, Z = L^{-1} Y, Zs = Z diag(q)^{-1/2}
    (``_kernel_gradient``): one triangular solve and one (N, D) x (D, N) product per
    evaluation, about 4x less work than autograd through ``solve_triangular`` when D = 1152,
    and no explicit inverse of the D = 1152 route. K must be symmetric (only its lower
    triangle is read); the returned gradient is symmetric.
    """

    @staticmethod
    def forward(ctx, K: Tensor, Y: Tensor) -> Tensor:
        n, dim = Y.shape
        L = torch.linalg.cholesky(K)
        Z = torch.linalg.solve_triangular(L, Y, upper=False)
        q = torch.einsum("nd,nd->d", Z, Z)
        ctx.save_for_backward(L, Z, q)
        return dim * torch.log(torch.diagonal(L)).sum() + 0.5 * n * torch.log(q).sum()

    @staticmethod
    def backward(ctx, grad: Tensor):
        L, Z, q = ctx.saved_tensors
        n, dim = Z.shape
        G, _ = _kernel_gradient(L, Z * torch.rsqrt(q), float(dim), float(n))
        return grad * G, None


class _GaussianNLL(torch.autograd.Function):
    """F(K, Y) = D/2 log|K| + 1/2 tr(K^{-1} Y Y^T) (the dynamics GP, shared kernel over D
    columns), with a hand-written gradient.

    dF/dK = 1/2 (D K^{-1} - W W^T), dF/dY = W, W = K^{-1} Y = L^{-T} L^{-1} Y
    (``_kernel_gradient``): the same value as autograd through ``cholesky`` and
    ``solve_triangular``, without the backward of the Cholesky factorization (measured ~2x
    faster for the dynamics term on a few hundred to 1800 pairs).
    """

    @staticmethod
    def forward(ctx, K: Tensor, Y: Tensor) -> Tensor:
        L = torch.linalg.cholesky(K)
        Z = torch.linalg.solve_triangular(L, Y, upper=False)
        ctx.save_for_backward(L, Z)
        return Y.shape[1] * torch.log(torch.diagonal(L)).sum() + 0.5 * (Z * Z).sum()

    @staticmethod
    def backward(ctx, grad: Tensor):
        L, Z = ctx.saved_tensors
        _, dim = Z.shape
        G, W = _kernel_gradient(L, Z, float(dim), 1.0)
        if W is None:  # many columns (not the dynamics' d): K^{-1} Y by two solves
            W = torch.linalg.solve_triangular(L.T, Z, upper=True)
        return grad * G, grad * W


class _ProjectedProfiledNLL(torch.autograd.Function):
    """``_ProfiledNLL`` of the columns Y_hat = U C, each column y_d replaced by its projection
    U c_d onto an orthonormal basis U (N, r) of r << D directions, with a hand-written
    gradient. Every column keeps its own profiled scale (q_d = c_d^T U^T K^{-1} U c_d), so
    at r = rank Y (U spanning the columns) this is ``_ProfiledNLL`` of Y itself.

    F = D/2 log|K| + N/2 sum_d log q_d; with V = L^{-1} U (N^2 r), B = V^T V, q = diag(C^T B
    C) (r^2 D); dF/dK = 1/2 (D K^{-1} - N P S P^T), P = K^{-1} U, S = C diag(q)^{-1} C^T:
    O(N^3 + N^2 r + r^2 D) per evaluation instead of O(N^3 + N^2 D).
    """

    @staticmethod
    def forward(ctx, K: Tensor, U: Tensor, C: Tensor) -> Tensor:
        n = K.shape[0]
        dim = C.shape[1]
        L = torch.linalg.cholesky(K)
        V = torch.linalg.solve_triangular(L, U, upper=False)
        q = torch.einsum("rd,rd->d", C, (V.T @ V) @ C)
        ctx.save_for_backward(L, V, C, q)
        return dim * torch.log(torch.diagonal(L)).sum() + 0.5 * n * torch.log(q).sum()

    @staticmethod
    def backward(ctx, grad: Tensor):
        L, V, C, q = ctx.saved_tensors
        n, dim = L.shape[0], C.shape[1]
        P = torch.linalg.solve_triangular(L.T, V, upper=True)    # K^{-1} U
        S = (C / q) @ C.T
        G = torch.cholesky_inverse(L)
        G.mul_(float(dim)).sub_(float(n) * (P @ S @ P.T))
        return grad * 0.25 * (G + G.T), None, None


def projected_observation_nll(X: Tensor, U: Tensor, C: Tensor, log_lengthscale: Tensor,
                              log_noise: Tensor, jitter: float = 1e-8,
                              sqdist: Tensor | None = None) -> Tensor:
    """``observation_nll`` of the columns U C (``_ProjectedProfiledNLL``): the feature term
    with ``GPDMConfig.feature_rank``. U (N, r) orthonormal, C (r, D) the columns'
    coefficients."""
    K, const = _observation_kernel(X, C.shape[1], log_lengthscale, log_noise, jitter, sqdist)
    return _ProjectedProfiledNLL.apply(K, U.contiguous(), C.contiguous()) + const


def _observation_kernel(X: Tensor, dim: int, log_lengthscale: Tensor, log_noise: Tensor,
                        jitter: float, sqdist: Tensor | None) -> tuple[Tensor, float]:
    """The observation GP's kernel matrix on X and the profiled objective's constant for
    ``dim`` output columns."""
    n = X.shape[0]
    kern = RBFKernel(torch.zeros((), dtype=X.dtype), log_lengthscale)
    sq = squared_distances(X, X) if sqdist is None else sqdist
    K = add_diagonal(kern.from_sqdist(sq), torch.exp(log_noise), jitter)
    return K, 0.5 * n * dim * (1.0 + math.log(2 * math.pi) - math.log(n))


def observation_nll(X: Tensor, Y: Tensor, log_lengthscale: Tensor, log_noise: Tensor,
                    jitter: float = 1e-8, sqdist: Tensor | None = None) -> Tensor:
    """-log p(Y | X) of one observation GP with W profiled out (Wang et al. Eq. 4, closed W).

    ``sqdist``: the squared distances of X if already computed (shared by the two spaces).
    """
    K, const = _observation_kernel(X, Y.shape[1], log_lengthscale, log_noise, jitter, sqdist)
    return _ProfiledNLL.apply(K, Y.contiguous()) + const


def dynamics_nll(X: Tensor, in_idx: Tensor, out_idx: Tensor, hyper: HyperParams,
                 jitter: float = 1e-8, sqdist: Tensor | None = None) -> Tensor:
    """-log p(X_out | X_in) of the dynamics GP over within-sequence pairs (Wang et al. Eq. 10).

    ``sqdist``: the squared distances of all of X, if already computed.
    """
    Xin, Xout = X[in_idx], X[out_idx]
    m, d = Xout.shape
    kern = RBFLinearKernel.from_logs(hyper.dyn_log_rbf_variance, hyper.dyn_log_lengthscale,
                                     hyper.dyn_log_linear_variance)
    sq = squared_distances(Xin, Xin) if sqdist is None else sqdist[in_idx][:, in_idx]
    K = add_diagonal(kern.from_sqdist(sq, Xin, Xin), torch.exp(hyper.dyn_log_noise), jitter)
    return _GaussianNLL.apply(K, Xout.contiguous()) + 0.5 * m * d * math.log(2 * math.pi)


def x1_nll(X: Tensor, first_idx: Tensor, x1_std: float) -> Tensor:
    """-sum_s log N(x_1^s; 0, s_1^2 I): the prior on each chain's first point."""
    x1 = X[first_idx]
    s, d = x1.shape
    return 0.5 * (x1 * x1).sum() / x1_std**2 + 0.5 * s * d * math.log(2 * math.pi * x1_std**2)


def hyperprior_nll(hyper: HyperParams) -> Tensor:
    """-log p(theta) for p ∝ prod 1/theta in Wang's parametrization.

    theta = (1/l^2, 1/sigma^2) per observation GP, (a1, 1/l_D^2, a3, 1/sigma_D^2) for the
    dynamics; in log-parameters: sum of -2 log l, -log sigma^2, log a1, log a3.
    """
    out = -2.0 * hyper.pose_log_lengthscale - hyper.pose_log_noise
    if hyper.has_features:
        out = out - 2.0 * hyper.feature_log_lengthscale - hyper.feature_log_noise
    out = out + hyper.dyn_log_rbf_variance - 2.0 * hyper.dyn_log_lengthscale
    out = out + hyper.dyn_log_linear_variance - hyper.dyn_log_noise
    return out


def pair_nll(X: Tensor, pairs: Tensor | None, pair_weight: float) -> Tensor:
    """M2 term pair_weight / 2 * sum ||x_a - x_b||^2 over the given index pairs (K, 2)."""
    if pairs is None or pairs.numel() == 0 or pair_weight == 0.0:
        return torch.zeros((), dtype=X.dtype)
    diff = X[pairs[:, 0]] - X[pairs[:, 1]]
    return 0.5 * pair_weight * (diff * diff).sum()


def objective_terms(X: Tensor, hyper: HyperParams, data: GPDMData,
                    settings: ObjectiveSettings = ObjectiveSettings()) -> dict[str, Tensor]:
    """Every term of the negative log posterior, already weighted, and their sum ``total``."""
    if X.shape[0] != data.n:
        raise ValueError(f"X has {X.shape[0]} rows, the data {data.n}")
    if (data.Yv is not None) != hyper.has_features:
        raise ValueError("features and feature hyper-parameters must be given together")
    d = X.shape[1]
    jit = settings.jitter
    sq = squared_distances(X, X)
    terms = {"pose": observation_nll(X, data.Yp, hyper.pose_log_lengthscale,
                                     hyper.pose_log_noise, jit, sq)}
    if data.Yv is not None and data.feature_basis is not None:
        U, C = data.feature_basis
        terms["feature"] = settings.lambda_v * projected_observation_nll(
            X, U, C, hyper.feature_log_lengthscale, hyper.feature_log_noise, jit, sq)
    elif data.Yv is not None:
        terms["feature"] = settings.lambda_v * observation_nll(
            X, data.Yv, hyper.feature_log_lengthscale, hyper.feature_log_noise, jit, sq)
    terms["dynamics"] = settings.dynamics_weight(data, d) * dynamics_nll(
        X, data.in_idx, data.out_idx, hyper, jit, sq)
    terms["x1"] = x1_nll(X, data.first_idx, settings.x1_std)
    terms["hyperprior"] = hyperprior_nll(hyper)
    terms["pairs"] = pair_nll(X, settings.pairs, settings.pair_weight)
    terms["total"] = sum(v for k, v in terms.items())
    return terms


def neg_log_posterior(X: Tensor, hyper: HyperParams, data: GPDMData,
                      settings: ObjectiveSettings = ObjectiveSettings()) -> Tensor:
    """The scalar MAP objective E(X, theta) (see the module docstring)."""
    return objective_terms(X, hyper, data, settings)["total"]


__all__ = [
    "DEFAULT_BOUNDS",
    "Box",
    "GPDMData",
    "HyperParams",
    "ObjectiveSettings",
    "dynamics_nll",
    "dynamics_pairs",
    "effective_dims",
    "hyperprior_nll",
    "neg_log_posterior",
    "objective_terms",
    "observation_nll",
    "pair_nll",
    "projected_observation_nll",
    "x1_nll",
]


"""MAP learning of the GPDM with a shared latent space (Sec. 3.1-3.2; L2 of Sec. 4.4).

``fit_gpdm`` prepares the data, initializes X by PCA, minimizes objective.neg_log_posterior by
L-BFGS (strong-Wolfe line search) over X and the log hyper-parameters, and returns a
``GPDM`` and a report. Seeded and deterministic (for a fixed torch thread count).

Decisions
---------
- Data: poses and features are centred (mean only, see model.py); constant columns (e.g. the
  joints with no degree of freedom) are left out of the objective (their q_k would be 0).
- Weighting: lambda_V = feature_weight * D_P / D_V on the feature term (objective.py), so with
  feature_weight = 1 both spaces have the same total influence, that of the 51 pose dimensions.
- Latent scale: the objective is invariant to scaling X (with the length scales and kernel
  amplitudes) except for the dynamics density's Jacobian, which would pull X towards 0 without
  end (and would make the M2 pair term trivial). The scale is therefore fixed: X is
  parametrized as latent_scale * Z / rms(Z) (rms over all N*d entries, latent_scale = 1).
- Hyper-parameters: optimized as unconstrained raw values mapped into a box of log values
  (objective.Box, objective.DEFAULT_BOUNDS); with it the objective is bounded below.
- PCA initialization: each block (active pose columns, active feature columns) centred and
  scaled as a whole to a total variance of 1 (poses) and feature_weight (features), the ratio
  of their total weights in the objective (equal by default); columns keep their relative
  scale within a block (per-column standardization blew near-constant joint-angle jitter up
  and gave a gait loop twice as open on CMU 35_01). The first d principal scores (signs
  fixed: largest loading positive), plus seeded noise of relative size ``init_noise`` (it
  breaks the symmetry of unused dimensions), scaled to rms latent_scale.
- Feature rank (``feature_rank``, an approximation, off by default: the paper's GPDM sees every
  feature dimension). When set to r, the feature term of the *objective* sees each centred
  active feature column y_d as its projection U c_d onto r directions U (N x r, orthonormal):
  the first principal directions of the columns scaled to unit norm (``feature_basis``; the
  profiled objective is scale-free per column, so loud columns must not choose them).
  Every column keeps its own profiled scale (q_d = c_d^T U^T K^{-1} U c_d,
  ``objective._ProjectedProfiledNLL``) and lambda_V stays the full objective's, so at r >=
  rank (N - 1 for centred data) it is the full objective, to rounding; the cost per
  evaluation drops from O(N^3 + N^2 D_V) to O(N^3 + N^2 r + r^2 D_V). The fitted model
  (``GPDM.build``) still holds every feature column, so f_O^V and the tracker's Eq. 1
  distance are in the full feature space; only X and the hyper-parameters learnt differ.
  (An earlier form fed the objective r principal scores instead of the columns: one profiled
  scale per score, not per column, and lambda_V = D_P / r; it cost 6-50 mm on tracking.)
  Measured on the tuning sets (``tools/experiment/tuning.toml`` quick banks, M5, seeds 0-7;
  four cross-subject clips / the 13_31 window, mm): every feature 65.8 / 162.5, rank 32
  66.3 / 162.3, rank 64 66.8 / 163.0, rank 128 65.8 / 163.0; but the demo (seed 0) M5 13.5
  -> 17.7 mm at rank 32 (M3 15.7 -> 36.2), 12.9 at rank 128, where its models of fewer than
  129 samples are exact. Training time (bench/train.py, 6 actions of 100 frames to the stop
  rule, separate runs, load 1.6-3.6): the independent route 85.0 CPU s with every feature,
  40.9 at rank 32, 62.5 at rank 128. Not free at 32, so it stays off.
- NaN guard: an evaluation that fails (non-finite value or a failed Cholesky) stops the
  optimization; the best finite point seen is kept and the report says ``stopped: "nan"``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import torch

from hulltrack.motion.gpdm.model import GPDM
from hulltrack.motion.gpdm.objective import (
    Box,
    GPDMData,
    HyperParams,
    ObjectiveSettings,
    effective_dims,
    objective_terms,
)
from hulltrack.motion.threads import torch_threads

Tensor = torch.Tensor
ProgressFn = Callable[[int, int, float], None]


@dataclass(frozen=True)
class GPDMConfig:
    """Settings of ``fit_gpdm``.

    latent_dim : d, 6 in the paper.
    max_iter : maximum number of L-BFGS iterations.
    feature_weight : total influence of the feature term relative to the pose term
        (lambda_V = feature_weight * D_P / D_V).
    balanced : balanced GPDM, dynamics term times D_eff / d.
    seed : seed of the initialization noise.
    latent_scale : fixed rms of X.
    x1_std : std of the Gaussian prior on each sequence's first latent point.
    pair_weight : 1/s^2 of the M2 pair term (used when ``pairs`` are given); 100 by default,
        i.e. paired samples are pulled to within s = 0.1 of each other (latent rms 1).
    init_noise : relative size of the seeded noise added to the PCA initialization.
    init_lengthscale, init_noise_variance : initial observation GP length scale and noise.
    init_dyn : initial dynamics (a1, l_D, a3, sigma_D^2).
    bounds : overrides of objective.DEFAULT_BOUNDS.
    jitter : kernel diagonal jitter.
    tolerance_grad, tolerance_change, history_size : L-BFGS settings.
    rel_tolerance : 0 (default, off) or the relative stop rule: training stops ("converged")
        when the best objective improved by less than rel_tolerance * |objective| over the
        last ``stall_window`` iterations. L-BFGS's own tolerances are absolute and, on the
        GPDM, are practically never met (a 300-frame action model still gained ~3e-5 of
        |E| per 50 iterations after 5000 iterations); this rule is scale-free, so an action
        model and a unified model of all frames are stopped alike.
    stall_window : iterations over which rel_tolerance is judged (checked every ``chunk``).
    chunk : L-BFGS iterations between progress reports / NaN checks.
    feature_rank : None (default, every feature column) or r: the objective's feature term
        sees each column's projection onto r shared directions, each column keeping its own
        profiled scale (an approximation, exact at r >= N - 1, see the module docstring; the
        fitted model keeps every column).
    num_threads : torch threads during the fit, restored afterwards (None: leave torch's
        setting). **Decided** 1: at these sizes (N <= a few thousand) threads gain little, and
        on a shared 2-core machine a busy second core makes each OpenMP region wait, which
        measured ~10x slower than one thread.
    """

    latent_dim: int = 6
    max_iter: int = 200
    feature_weight: float = 1.0
    balanced: bool = True
    seed: int = 0
    latent_scale: float = 1.0
    x1_std: float = 1.0
    pair_weight: float = 100.0
    init_noise: float = 1e-3
    init_lengthscale: float = 1.0
    init_noise_variance: float = 1e-2
    init_dyn: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1e-2)
    bounds: dict[str, tuple[float, float]] | None = None
    jitter: float = 1e-8
    tolerance_grad: float = 1e-6
    tolerance_change: float = 1e-10
    history_size: int = 20
    chunk: int = 10
    num_threads: int | None = 1
    feature_rank: int | None = None
    rel_tolerance: float = 0.0
    stall_window: int = 50

    def __post_init__(self) -> None:
        if self.latent_dim < 1:
            raise ValueError(f"latent_dim must be >= 1, got {self.latent_dim}")
        if self.max_iter < 0:
            raise ValueError(f"max_iter must be >= 0, got {self.max_iter}")
        if self.feature_weight <= 0 or self.latent_scale <= 0 or self.x1_std <= 0:
            # feature_weight 0 would leave the feature GP's hyper-parameters to the prior alone
            raise ValueError("feature_weight, latent_scale and x1_std must be > 0")
        if self.rel_tolerance < 0 or self.stall_window < 1:
            raise ValueError(f"rel_tolerance must be >= 0 and stall_window >= 1, got "
                             f"{self.rel_tolerance}, {self.stall_window}")
        if self.feature_rank is not None and self.feature_rank < 1:
            raise ValueError(f"feature_rank must be None or >= 1, got {self.feature_rank}")

    def to_dict(self) -> dict[str, Any]:
        """Plain values of every field (tuples stay tuples)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GPDMConfig:
        """The config of ``to_dict`` or of its JSON form (lists become tuples again).

        Keys that are no field are ignored, and missing fields take their defaults, so that a
        config recorded by another version of hulltrack still reads.
        """
        names = {f.name for f in fields(cls)}

        def tup(v: Any) -> Any:
            return tuple(v) if isinstance(v, list) else v

        kwargs = {k: ({kk: tup(vv) for kk, vv in v.items()} if isinstance(v, dict) else tup(v))
                  for k, v in d.items() if k in names}
        return cls(**kwargs)


def _stack(seqs: list[np.ndarray], what: str, dim: int | None = None) -> tuple[np.ndarray, list[int]]:
    if not isinstance(seqs, (list, tuple)) or len(seqs) == 0:
        raise ValueError(f"{what}: expected a non-empty list of (T_i, D) arrays")
    arrs, lengths = [], []
    for i, s in enumerate(seqs):
        a = np.asarray(s, dtype=np.float64)
        if a.ndim != 2 or a.shape[0] < 1:
            raise ValueError(f"{what}[{i}]: expected a (T, D) array, got shape {a.shape}")
        if dim is None:
            dim = a.shape[1]
        if a.shape[1] != dim:
            raise ValueError(f"{what}[{i}]: {a.shape[1]} columns, expected {dim}")
        bad = np.argwhere(~np.isfinite(a))
        if bad.size:
            raise ValueError(f"{what}[{i}]: non-finite value at frame {bad[0, 0]}, column {bad[0, 1]}")
        arrs.append(a)
        lengths.append(a.shape[0])
    return np.concatenate(arrs, 0), lengths


def active_columns(Y: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    """Boolean mask of the non-constant columns of Y (std > rtol * max std)."""
    std = Y.std(0)
    top = std.max() if std.size else 0.0
    return std > max(rtol * top, 1e-300)


def feature_basis(Yc: np.ndarray, rank: int) -> tuple[np.ndarray, np.ndarray, float]:
    """The objective's feature basis of ``GPDMConfig.feature_rank``: U (N, r) orthonormal, the
    first r principal directions of the centred columns Yc (N, D) each scaled to unit norm,
    and C = U^T Yc (r, D), so that column d is seen as U c_d; and the mean over columns of
    the share of its energy the projection keeps.

    Unit columns, because the profiled objective is invariant to each column's scale (Wang
    et al.'s closed-form W): the directions that matter are those shared by many columns, not
    by the loudest ones. r = min(rank, N, D) less the directions without variance (centred
    rows span N - 1 at most; below 1e-10 of the largest eigenvalue is rounding). From the
    eigendecomposition of the N x N Gram matrix, deterministic; a column whose projection
    keeps less than 1e-9 of its energy would make log q_d -inf and is left out (its mask).
    """
    n, dim = Yc.shape
    norms = np.linalg.norm(Yc, axis=0)
    Yn = Yc / np.where(norms > 0, norms, 1.0)
    w, U = np.linalg.eigh(Yn @ Yn.T)
    order = np.argsort(w)[::-1][:min(rank, n, dim)]
    order = order[w[order] > 1e-10 * max(float(w[order[0]]), 0.0)] if len(order) else order
    U = U[:, order]
    share = np.sum((U.T @ Yn) ** 2, axis=0)
    return U, U.T @ Yc, share


def pca_init(blocks: list[tuple[np.ndarray, float]], d: int, rng: np.random.Generator,
             init_noise: float, latent_scale: float) -> np.ndarray:
    """PCA latents of the concatenated, block-standardized data [(Y (N, D), share), ...].

    Each block is centred and scaled to a total variance (sum over its columns) equal to its
    ``share``; columns keep their relative scales inside a block (standardizing every column
    would blow near-constant jitter columns up to the size of a hip swing). The first d
    principal scores (deterministic signs), plus seeded noise of relative size init_noise,
    scaled to rms latent_scale. Missing components (rank < d) start as the noise only.
    """
    parts = []
    for Y, w in blocks:
        Yc = Y - Y.mean(0)
        total = math.sqrt(float(np.sum(Yc.var(0))))
        parts.append(Yc * math.sqrt(w) / total)
    A = np.concatenate(parts, 1)
    U, S, Vt = np.linalg.svd(A, full_matrices=False)
    k = min(d, S.size)
    # sign convention of sklearn's svd_flip: the largest loading of each component is positive
    signs = np.sign(Vt[np.arange(k), np.argmax(np.abs(Vt[:k]), axis=1)])
    signs[signs == 0] = 1.0
    X = np.zeros((A.shape[0], d))
    X[:, :k] = U[:, :k] * (S[:k] * signs)
    rms = np.sqrt(np.mean(X**2))
    if not rms > 0:
        rms = 1.0
    X = X / rms
    X = X + init_noise * rng.standard_normal(X.shape)
    return latent_scale * X / np.sqrt(np.mean(X**2))


class _NonFinite(Exception):
    pass


def fit_gpdm(poses: list[np.ndarray], features: list[np.ndarray] | None = None,
             config: GPDMConfig = GPDMConfig(), pairs: np.ndarray | None = None,
             progress: ProgressFn | None = None) -> tuple[GPDM, dict[str, Any]]:
    """Learn a GPDM with shared latent space from one or more training sequences (MAP).

    Parameters
    ----------
    poses : list of (T_i, Dp) arrays
        Poses of each training sequence (51-D in hulltrack; any Dp is accepted). Each
        sequence starts its own dynamics chain.
    features : list of (T_i, Dv) arrays, optional
        Normalized image features of the same frames; None for a pose-only GPDM.
    config : GPDMConfig
    pairs : (K, 2) int array, optional
        Indices into the concatenated frames of samples pulled together in latent space (the
        M2 topological term, weight ``config.pair_weight``).
    progress : callable(iteration, max_iter, objective), optional
        Called every ``config.chunk`` iterations (the CLI draws a bar).

    Returns
    -------
    (GPDM, report) with report keys: iterations, evaluations, initial_objective, objective,
    terms, seconds, stopped ("converged" | "max_iter" | "nan"), stop_rule ("lbfgs_tolerance" |
    "rel_tolerance" | "max_iter" | "nan"), n_frames, lambda_v,
    dynamics_weight, active_pose_dims, active_feature_dims, hyper (natural values).
    """
    t0 = time.perf_counter()
    Yp_all, lengths = _stack(poses, "poses")
    Yv_all = None
    if features is not None:
        Yv_all, flen = _stack(features, "features")
        if flen != lengths:
            raise ValueError(f"features: sequence lengths {flen} differ from poses {lengths}")
    n = Yp_all.shape[0]
    act_p = active_columns(Yp_all)
    if not act_p.any():
        raise ValueError("poses: every column is constant, nothing to learn")
    Yp = Yp_all[:, act_p]
    Yv, act_v = None, None
    if Yv_all is not None:
        act_v = active_columns(Yv_all)
        if not act_v.any():
            raise ValueError("features: every column is constant")
        Yv = Yv_all[:, act_v]
    basis, feature_kept = None, None
    if Yv is not None and config.feature_rank is not None and config.feature_rank < Yv.shape[1]:
        U, C, share = feature_basis(Yv - Yv.mean(0), config.feature_rank)
        keep = share > 1e-9
        Yv, basis, feature_kept = Yv[:, keep], (U, C[:, keep]), float(share[keep].mean())
    lambda_v = config.feature_weight * Yp.shape[1] / Yv.shape[1] if Yv is not None else 0.0

    data = GPDMData.create(Yp - Yp.mean(0), None if Yv is None else Yv - Yv.mean(0), lengths,
                           basis)
    pair_t = None
    if pairs is not None:
        pr = np.asarray(pairs)
        if pr.ndim != 2 or pr.shape[1] != 2 or not np.issubdtype(pr.dtype, np.integer):
            raise ValueError(f"pairs: expected a (K, 2) integer array, got {pr.shape} {pr.dtype}")
        if pr.size and (pr.min() < 0 or pr.max() >= n):
            raise ValueError(f"pairs: indices must lie in [0, {n}), got [{pr.min()}, {pr.max()}]")
        pair_t = torch.from_numpy(pr.astype(np.int64))
    settings = ObjectiveSettings(lambda_v=lambda_v, balanced=config.balanced,
                                 x1_std=config.x1_std, pairs=pair_t,
                                 pair_weight=config.pair_weight if pair_t is not None else 0.0,
                                 jitter=config.jitter)

    rng = np.random.default_rng(config.seed)
    # the blocks' shares of the total variance match their total weights in the objective
    # (D_P and lambda_V D_V = feature_weight D_P)
    blocks = [(Yp, 1.0)] + ([(Yv, config.feature_weight)] if Yv is not None else [])
    X0 = pca_init(blocks, config.latent_dim, rng, config.init_noise, config.latent_scale)

    has_f = Yv is not None
    names = HyperParams.names(has_f)
    box = Box.for_names(names, config.bounds)
    a1, ld, a3, sd = config.init_dyn
    h0 = HyperParams.initial(has_f, config.init_lengthscale, config.init_noise_variance,
                             a1, ld, a3, sd)
    Z = torch.tensor(X0, dtype=torch.float64, requires_grad=True)
    raw = box.unconstrain(h0.to_vector()).clone().requires_grad_(True)

    def latents(Zt: Tensor) -> Tensor:
        return config.latent_scale * Zt / torch.sqrt(torch.mean(Zt * Zt))

    def evaluate(Zt: Tensor, rawt: Tensor) -> dict[str, Tensor]:
        hp = HyperParams.from_vector(box.constrain(rawt), has_f)
        return objective_terms(latents(Zt), hp, data, settings)

    with torch_threads(config.num_threads):
        stopped = rule = "max_iter"
        n_eval = 0
        best: dict[str, Any] = {"loss": math.inf, "Z": Z.detach().clone(), "raw": raw.detach().clone()}
        with torch.no_grad():
            try:
                initial = float(evaluate(Z, raw)["total"])
            except torch.linalg.LinAlgError as exc:
                raise ValueError(f"GPDM: the initial kernel matrices are not positive definite "
                                 f"({exc}); check the jitter and bounds") from exc
        if not math.isfinite(initial):
            raise ValueError(f"GPDM: the initial objective is {initial}; check the data")
        opt = torch.optim.LBFGS([Z, raw], lr=1.0, max_iter=max(1, config.chunk),
                                tolerance_grad=config.tolerance_grad,
                                tolerance_change=config.tolerance_change,
                                history_size=config.history_size, line_search_fn="strong_wolfe")

        def closure() -> Tensor:
            nonlocal n_eval
            opt.zero_grad()
            n_eval += 1
            try:
                loss = evaluate(Z, raw)["total"]
            except torch.linalg.LinAlgError as exc:
                raise _NonFinite(str(exc)) from exc
            if not torch.isfinite(loss):
                raise _NonFinite(f"objective {float(loss.detach())}")
            loss.backward()
            if not (torch.isfinite(Z.grad).all() and torch.isfinite(raw.grad).all()):
                raise _NonFinite("non-finite gradient")
            lv = float(loss.detach())
            if lv < best["loss"]:
                best.update(loss=lv, Z=Z.detach().clone(), raw=raw.detach().clone())
            return loss

        iters = 0
        history: list[tuple[int, float]] = [(0, initial)]  # (iterations, best objective)
        while iters < config.max_iter:
            step = min(config.chunk, config.max_iter - iters)
            opt.param_groups[0]["max_iter"] = step
            opt.param_groups[0]["max_eval"] = 4 * step
            state = opt.state[Z]
            before = state.get("n_iter", 0)
            evals_before = n_eval
            try:
                opt.step(closure)
            except _NonFinite:
                stopped = rule = "nan"
                break
            done = state.get("n_iter", 0) - before
            iters += done
            if progress is not None:
                progress(iters, config.max_iter, best["loss"])
            if done < step and n_eval - evals_before < 4 * step:  # met an L-BFGS tolerance
                stopped, rule = "converged", "lbfgs_tolerance"
                break
            history.append((iters, best["loss"]))
            if config.rel_tolerance > 0 and iters >= config.stall_window:
                # best objective stall_window iterations ago (or the latest chunk end before)
                then = next(f for it, f in reversed(history) if it <= iters - config.stall_window)
                if then - best["loss"] < config.rel_tolerance * abs(best["loss"]):
                    stopped, rule = "converged", "rel_tolerance"
                    break
        with torch.no_grad():
            Z.copy_(best["Z"])
            raw.copy_(best["raw"])
            terms = {k: float(v) for k, v in evaluate(Z, raw).items()}
            X = latents(Z).detach().clone()
            hyper = HyperParams.from_vector(box.constrain(raw).detach().clone(), has_f)

    cfg = asdict(config)
    report: dict[str, Any] = {
        "iterations": int(opt.state[Z].get("n_iter", 0)),
        "evaluations": n_eval,
        "initial_objective": initial,
        "objective": terms["total"],
        "terms": terms,
        "seconds": time.perf_counter() - t0,
        "stopped": stopped,
        "stop_rule": rule,
        "n_frames": n,
        "seq_lengths": list(lengths),
        "lambda_v": lambda_v,
        "dynamics_weight": settings.dynamics_weight(data, config.latent_dim),
        "effective_dims": effective_dims(data, lambda_v),
        "active_pose_dims": int(act_p.sum()),
        "active_feature_dims": None if act_v is None else int(act_v.sum()),
        "objective_feature_dims": None if Yv is None else int(Yv.shape[1]),
        "objective_feature_rank": None if basis is None else int(basis[0].shape[1]),
        "feature_energy_kept": feature_kept,
        "hyper": {k.replace("log_", ""): math.exp(v) for k, v in hyper.to_dict().items()},
    }
    model = GPDM.build(X, lengths, hyper, Yp_all, Yv_all, jitter=config.jitter,
                       settings=cfg, report=report)
    return model, report

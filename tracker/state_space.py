"""The bank's models as one state-space model over (model, latent point) particles.

As in N. Chopin's *particles*, where a ``FeynmanKac`` model (M0, M, logG) is apart from the
``SMC`` loop, this module holds what the paper says about one particle and knows nothing of
the methods' policies (``tracker.policies``) or of the loop (``tracker.smc``). Its public steps
are those of NOTES.md "Tracking with multiple models":

- ``spread`` (step 1): n particles split as evenly as possible over the models (the remainder
  to models chosen at random), each at a random training latent of its model plus Gaussian
  diffusion of ``spread_diffusion`` times the model's diffusion scale;
- ``propagate`` (step 2) = ``resample`` (by the previous weights, ``tracker.resampling``),
  ``drift`` (each particle by its model's dynamics mean f_D) and ``diffuse`` (Eq. 2);
- ``portal_moves`` (step 2, Sec. 4.3): moves between models through the synthesized samples;
- ``log_weight`` (step 3): log c of Eq. 1 (``tracker.likelihood``);
- ``model_scores`` and ``estimate`` (step 4): each model's summed likelihood, and the pose
  f_O^P of the likelihood-weighted mean latent of one model's particles.

Particles are ``x`` (P, d) torch (the predictors' dtype) and ``mid`` (P,) int64, their models,
always sorted by model: each model's particles are one contiguous slice (``bounds``), so that
every step makes one batched call per model. Every random draw comes from the Generator the
caller passes, in a fixed order, so that the same seed gives the same track.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from scipy.spatial.distance import cdist

from hulltrack.motion.skeleton import POSE_DIM
from hulltrack.tracker.config import TrackerConfig
from hulltrack.tracker.likelihood import ModelLikelihood, normalize_log_weights, sliced_scores
from hulltrack.tracker.protocols import ActionModelLike, BankLike
from hulltrack.tracker.refine import refine_latent
from hulltrack.tracker.resampling import SCHEMES

__all__ = ["BankStateSpace", "LatentModel", "median_step", "model_bounds", "sample_labels"]


def _np(a: Any) -> np.ndarray:
    if hasattr(a, "detach"):
        a = a.detach().cpu().numpy()
    return np.asarray(a, dtype=np.float64)


def median_step(X: np.ndarray) -> float:
    """The median distance between consecutive training latents (N, d): how far one frame of
    motion moves in a model's latent space; 0.0 with fewer than two latents."""
    steps = np.linalg.norm(np.diff(np.asarray(X), axis=0), axis=1)
    return float(np.median(steps)) if len(steps) else 0.0


def model_bounds(mid: np.ndarray, n_models: int) -> np.ndarray:
    """(n_models + 1,) slice bounds of each model's particles in the sorted ``mid``: model
    k's particles are ``mid[b[k]:b[k + 1]]``."""
    return np.searchsorted(mid, np.arange(n_models + 1), side="left")


def _call(fn: Callable, x: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    out = fn(x)
    return torch.as_tensor(out).to(dtype=dtype, device=x.device)


class LatentModel:
    """One bank model prepared for the hot path: frozen predictor, latents, portals, scale.

    ``scale`` is the model's diffusion scale (Eq. 2), by ``config.diffusion_scale``: "step",
    the median distance between consecutive training latents (how far one frame of motion
    moves in this space); "latent_spread", ``gpdm.latent_spread()`` averaged over dimensions;
    "dynamics_noise", ``gpdm.dynamics_noise()`` (sigma_D). A degenerate value falls back to
    the latents' mean standard deviation.
    """

    def __init__(self, am: ActionModelLike, config: TrackerConfig, dtype: torch.dtype,
                 device: torch.device) -> None:
        self.name = str(am.name)
        g = am.gpdm
        self.pred = g.predictor(dtype=dtype) if hasattr(g, "predictor") else g
        X = _np(g.X)
        if X.ndim != 2 or len(X) == 0 or not np.all(np.isfinite(X)):
            raise ValueError(f"model {self.name!r}: training latents must be finite (N, d)")
        self.X_np = X
        self.X = torch.as_tensor(X, dtype=dtype, device=device)
        self.n, self.d = X.shape
        self.sample_action = np.asarray(am.sample_action, dtype=str)
        ptm = getattr(am, "portal_target_model", None)
        ptl = getattr(am, "portal_target_latent", None)
        self.portal_model = (np.full(self.n, -1, np.int64) if ptm is None
                             else np.asarray(ptm, dtype=np.int64).reshape(-1))
        if len(self.portal_model) != self.n:
            raise ValueError(f"model {self.name!r}: {len(self.portal_model)} portal entries for "
                             f"{self.n} samples")
        lat = np.zeros((self.n, self.d)) if ptl is None else _np(ptl).reshape(self.n, -1)
        has = self.portal_model >= 0
        if lat.shape != (self.n, self.d) or not np.all(np.isfinite(lat[has])):
            raise ValueError(f"model {self.name!r}: portal target latents must be finite "
                             f"({self.n}, {self.d}) where a portal exists")
        self.portal_latent_np = np.where(has[:, None], lat, 0.0)
        self.has_portals = bool(np.any(self.portal_model >= 0))
        self.scale = self._scale(g, config.diffusion_scale)
        # the samples a spread starts from (``config.spread_samples``); all when none is real
        synth = getattr(am, "sample_is_synthetic", None)
        synth = np.zeros(self.n, bool) if synth is None else np.asarray(synth, bool).reshape(-1)
        real = np.flatnonzero(~synth) if config.spread_samples == "real" else np.arange(self.n)
        self.spread_rows = real if len(real) else np.arange(self.n)
        self.obs = ModelLikelihood(self.pred, dtype, device)
        self.jump_targets = (self.obs.at_points(self.X[torch.as_tensor(self.spread_rows)])
                             if config.jump_share > 0 else None)
        # set by BankStateSpace: the portal targets as a tensor, and their variance s_n^2 in
        # the target model (zero when the state space does not move particles)
        self.portal_latent = torch.as_tensor(self.portal_latent_np, dtype=dtype, device=device)
        self.portal_var = torch.zeros(self.n, dtype=dtype, device=device)

    def _scale(self, g: Any, source: str) -> float:
        if source == "step":
            s = median_step(self.X_np)
        elif source == "latent_spread":
            s = float(np.mean(_np(g.latent_spread())))
        else:
            s = float(np.mean(_np(g.dynamics_noise())))  # a standard deviation (motion/gpdm)
        if not np.isfinite(s) or s <= 0:
            # a degenerate model (one sample, constant latents): fall back to its latent std
            s = float(np.mean(self.X_np.std(axis=0))) or 1e-3
        return s


def sample_labels(X: np.ndarray, labels: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(Q,) the label of the training sample nearest (Euclidean, latent space) to each of the
    (Q, d) ``points``, among a model's (N, d) samples ``X`` and their (N,) ``labels``: how a
    latent point is named (``BankStateSpace.action``, the budget's model floor)."""
    return np.asarray(labels)[cdist(np.atleast_2d(points), X, "sqeuclidean").argmin(axis=1)]


class BankStateSpace:
    """The bank's models as one state-space model (the module docstring).

    Parameters
    ----------
    bank : ModelBank (motion/bank.py) or anything ``tracker.protocols.BankLike``.
    config : TrackerConfig (diffusion, spread, Eq. 1 weights, resampling, dtype, device).
    portals : prepare the portal moves (Sec. 4.3; M4 / M5): their targets' variances are
        computed once here.

    Attributes
    ----------
    models : list[LatentModel]; M = len(models); d latent dimension; feature_dim F.
    sigma : (M,) standard deviation of Eq. 2 in each model, ``diffusion * scale_m``.
    """

    def __init__(self, bank: BankLike, config: TrackerConfig, portals: bool) -> None:
        if not bank.models:
            raise ValueError("the bank has no models")
        self.bank_kind = bank.kind
        self.config = config
        self.portals = portals
        self.dtype = config.torch_dtype
        self.device = torch.device(config.device)
        self.models = [LatentModel(am, config, self.dtype, self.device) for am in bank.models]
        labels = getattr(bank, "pose_labels", None)
        for k, m in enumerate(self.models):
            # the action each sample's pose shows (a path's samples: the nearer end's)
            m.pose_label = (np.asarray(labels(k), dtype=str) if labels is not None
                            else m.sample_action)
        dims = {m.d for m in self.models}
        if len(dims) != 1:
            raise ValueError(f"all models need one latent dimension, got {sorted(dims)}")
        self.d = dims.pop()
        self.M = len(self.models)
        self.sigma = np.array([config.diffusion * m.scale for m in self.models])
        self._scheme = SCHEMES[config.resampling]
        if portals:
            self._prepare_portals()
        fdims = {m.obs.feature_dim for m in self.models}
        if len(fdims) != 1:
            raise ValueError(f"all models need one feature dimension, got {sorted(fdims)}")
        self.feature_dim = fdims.pop()

    def _prepare_portals(self) -> None:
        """The portal targets' variances s_n^2 in their target model (fixed points)."""
        for m in self.models:
            if not m.has_portals:
                continue
            bad = (m.portal_model >= self.M)
            if bad.any():
                raise ValueError(f"model {m.name!r}: portal to model {int(m.portal_model[bad][0])}"
                                 f" of a bank of {self.M}")
            for n in np.unique(m.portal_model[m.portal_model >= 0]):
                rows = np.flatnonzero(m.portal_model == n)
                var = _call(self.models[n].pred.variance, m.portal_latent[rows], self.dtype)
                m.portal_var[torch.as_tensor(rows)] = var.reshape(-1)

    # -- particle layout -------------------------------------------------------------------

    def bounds(self, mid: np.ndarray) -> np.ndarray:
        """(M+1,) slice bounds of each model's particles (mid sorted, ``model_bounds``)."""
        return model_bounds(mid, self.M)

    def sort(self, x: torch.Tensor, mid: np.ndarray) -> tuple[torch.Tensor, np.ndarray]:
        """x, mid ordered by model (stable: the order within a model is kept)."""
        order = np.argsort(mid, kind="stable")
        return x[torch.as_tensor(order, device=self.device)], mid[order]

    # -- step 1 ----------------------------------------------------------------------------

    def spread(self, n: int, rng: np.random.Generator,
               only: int | None = None) -> tuple[torch.Tensor, np.ndarray]:
        """Step 1: n particles split evenly over all models (or all in model ``only``), each
        at a random training latent of its model (``config.spread_samples``) plus diffusion."""
        if only is None:
            base, rem = divmod(n, self.M)
            per = np.full(self.M, base, dtype=np.int64)
            per[rng.permutation(self.M)[:rem]] += 1
        else:
            per = np.zeros(self.M, dtype=np.int64)
            per[only] = n
        xs, mids = [], []
        for k, m in enumerate(self.models):
            if per[k] == 0:
                continue
            rows = m.spread_rows[rng.integers(0, len(m.spread_rows), size=per[k])]
            noise = rng.standard_normal((per[k], self.d))
            xs.append(m.X_np[rows] + self.config.spread_diffusion * m.scale * noise)
            mids.append(np.full(per[k], k, dtype=np.int64))
        x = torch.as_tensor(np.concatenate(xs), dtype=self.dtype, device=self.device)
        return x, np.concatenate(mids)

    # -- step 2 ----------------------------------------------------------------------------

    def resample(self, logw: np.ndarray, rng: np.random.Generator,
                 n: int | None = None) -> np.ndarray:
        """(n,) ancestors drawn in proportion to exp(logw) by ``config.resampling``."""
        W, _ = normalize_log_weights(logw)
        if W is None:  # the loop leaves finite weights, but never divide by 0
            W = np.full(len(logw), 1.0 / len(logw))
        return self._scheme(W, len(logw) if n is None else n, rng)

    def resample_within(self, logw: np.ndarray, mid: np.ndarray, counts: np.ndarray,
                        rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Step 2 with the models' particle counts fixed: ``counts[k]`` ancestors drawn among
        model k's particles in proportion to their weights (``config.resampling``).

        Returns (ancestors sorted by model, new) where ``new`` (M,) counts the particles of
        the models that had none to draw from (no particle, or every weight vanished): the
        caller spreads those afresh.
        """
        b = self.bounds(mid)
        anc, new = [], np.zeros(self.M, dtype=np.int64)
        for k in range(self.M):
            if counts[k] == 0:
                continue
            W, _ = normalize_log_weights(logw[b[k]:b[k + 1]])
            if W is None:
                new[k] = counts[k]
                continue
            anc.append(b[k] + self._scheme(W, int(counts[k]), rng))
        return (np.concatenate(anc) if anc else np.zeros(0, dtype=np.int64)), new

    def drift(self, x: torch.Tensor, mid: np.ndarray,
              ancestors: np.ndarray) -> tuple[torch.Tensor, np.ndarray]:
        """f_D of each ancestor in its model: the drifted copies, sorted by model.

        f_D runs once per distinct ancestor (after resampling most particles are copies, and
        copies share their drift); mid is sorted, so the sorted distinct ancestors are
        grouped by model.
        """
        uniq, inverse = np.unique(ancestors, return_inverse=True)
        xu = x[torch.as_tensor(uniq, device=self.device)]
        mu = mid[uniq]
        b = self.bounds(mu)
        parts = []
        for k, m in enumerate(self.models):
            if b[k + 1] > b[k]:
                parts.append(_call(m.pred.dynamics_mean, xu[b[k]:b[k + 1]], self.dtype))
        x = torch.cat(parts)[torch.as_tensor(inverse, device=self.device)]
        mid = mu[inverse]
        if np.any(np.diff(mid) < 0):  # only for a scheme that returns unsorted ancestors
            x, mid = self.sort(x, mid)
        return x, mid

    def diffuse(self, x: torch.Tensor, mid: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
        """Eq. 2: isotropic Gaussian diffusion of standard deviation ``sigma[model]``."""
        noise = rng.standard_normal((len(mid), self.d)) * self.sigma[mid][:, None]
        return x + torch.as_tensor(noise, dtype=self.dtype, device=self.device)

    def propagate(self, x: torch.Tensor, mid: np.ndarray, logw: np.ndarray,
                  rng: np.random.Generator,
                  counts: np.ndarray | None = None) -> tuple[torch.Tensor, np.ndarray]:
        """Step 2: resample by the previous weights ``logw``, drift by f_D, diffuse (Eq. 2).

        ``counts`` (M,): the particles each model gets, resampled within the model
        (``resample_within``; a model without particles to draw from is spread afresh);
        None: one resampling over all particles (the paper).
        """
        if counts is None:
            x, mid = self.drift(x, mid, self.resample(logw, rng))
            return self.diffuse(x, mid, rng), mid
        anc, new = self.resample_within(logw, mid, counts, rng)
        parts_x, parts_m = [], []
        if len(anc):
            xd, md = self.drift(x, mid, anc)
            parts_x.append(self.diffuse(xd, md, rng))
            parts_m.append(md)
        for k in np.flatnonzero(new):
            xs, ms = self.spread(int(new[k]), rng, only=int(k))
            parts_x.append(xs)
            parts_m.append(ms)
        x, mid = torch.cat(parts_x), np.concatenate(parts_m)
        return self.sort(x, mid) if new.any() else (x, mid)

    def portal_moves(self, x: torch.Tensor, mid: np.ndarray, rng: np.random.Generator,
                     f: np.ndarray | None = None) -> tuple[torch.Tensor, np.ndarray]:
        """Step 2, Sec. 4.3: moves between models through the synthesized samples.

        A particle whose nearest training sample (Euclidean, in its model's latent space) has
        a portal moves to the portal's target model n, exactly at the portal's target latent,
        with probability 1 / (1 + exp(e_n - e_m)). ``config.portal_rule`` "variance" (the
        paper): e = the predictive variance s^2, the particle's at its place in m and the
        target latent's in n (precomputed); "likelihood" (default): e = -log c of Eq. 1 on the
        frame ``f`` (so the move follows the evidence; without ``f`` the variance rule
        applies). Returns x, mid re-sorted by model.
        """
        by_evidence = self.config.portal_rule == "likelihood" and f is not None
        u = rng.random(len(mid))
        b = self.bounds(mid)
        x = x.clone()
        mid = mid.copy()
        for k, m in enumerate(self.models):
            lo, hi = b[k], b[k + 1]
            if hi == lo or not m.has_portals:
                continue
            nn = torch.cdist(x[lo:hi], m.X).argmin(dim=1).cpu().numpy()
            target = m.portal_model[nn]
            cand = np.flatnonzero(target >= 0)
            if cand.size == 0:
                continue
            xc = x[lo:hi][torch.as_tensor(cand, device=self.device)]
            if by_evidence:
                e_m = -m.obs.log_c(xc, f, *self.config.eq1_weights)
                e_n = np.empty(len(cand))
                tl = m.portal_latent[torch.as_tensor(nn[cand], device=self.device)]
                for n in np.unique(target[cand]):
                    r = np.flatnonzero(target[cand] == n)
                    e_n[r] = -self.models[n].obs.log_c(tl[torch.as_tensor(r, device=self.device)],
                                                       f, *self.config.eq1_weights)
                # a side without a finite likelihood never attracts the particle
                with np.errstate(invalid="ignore"):
                    diff = np.nan_to_num(np.where(np.isfinite(e_m), e_m, np.inf)
                                         - np.where(np.isfinite(e_n), e_n, np.inf),
                                         nan=0.0, posinf=50.0, neginf=-50.0)
            else:
                s_m = _call(m.pred.variance, xc, self.dtype).reshape(-1).double().cpu().numpy()
                diff = s_m - m.portal_var[torch.as_tensor(nn[cand])].double().cpu().numpy()
            # exp(-e_n)/(exp(-e_m)+exp(-e_n)) = 1/(1+exp(e_n-e_m)), overflow-free
            p_move = 0.5 * (1.0 + np.tanh(0.5 * diff))
            go = cand[u[lo:hi][cand] < p_move]
            if go.size == 0:
                continue
            rows = torch.as_tensor(lo + go, device=self.device)
            x[rows] = m.portal_latent[torch.as_tensor(nn[go], device=self.device)]
            mid[lo + go] = target[go]
        return self.sort(x, mid)

    def evidence_jumps(self, x: torch.Tensor, mid: np.ndarray, f: np.ndarray,
                       rng: np.random.Generator, only: int | None = None
                       ) -> tuple[torch.Tensor, np.ndarray]:
        """Step 2's evidence jumps (``config.jump_share``), a data-driven proposal: each
        particle (of model ``only``, or of every model), with probability ``jump_share``,
        jumps within its model to one of the model's own training latents (``spread_rows``),
        drawn in proportion to Eq. 1 on the frame ``f`` (F,) or its best turn (S, F), plus
        Eq. 2's diffusion. The models' particle counts do not change.

        The jump is part of the transition model (as the heading filter's ``heading_jump``),
        so step 3's weights stay Eq. 1: a particle that the dynamics carried away from what
        the frame shows comes back without a re-spread. Returns (x, jumped (P,) bool).
        """
        jump = rng.random(len(mid)) < self.config.jump_share
        if only is not None:
            jump &= mid == only
        if not jump.any():
            return x, jump
        x = x.clone()
        b = self.bounds(mid)
        for k, m in enumerate(self.models):
            rows = b[k] + np.flatnonzero(jump[b[k]:b[k + 1]])
            if rows.size == 0:
                continue
            W, _ = normalize_log_weights(m.jump_targets.log_c(f, *self.config.eq1_weights))
            if W is None:
                jump[rows] = False
                continue
            pick = m.spread_rows[rng.choice(len(W), size=rows.size, p=W)]
            noise = rng.standard_normal((rows.size, self.d)) * self.sigma[k]
            x[torch.as_tensor(rows, device=self.device)] = torch.as_tensor(
                m.X_np[pick] + noise, dtype=self.dtype, device=self.device)
        return x, jump

    # -- step 3 ----------------------------------------------------------------------------

    def log_weight(self, x: torch.Tensor, mid: np.ndarray, f: np.ndarray) -> np.ndarray:
        """Step 3: (P,) float64 log c of Eq. 1 for every particle; -inf (never NaN) for a
        particle at a non-finite place or with a non-finite prediction.

        ``f`` (F,) is the frame's feature in the bank's normalized units; pass the same array
        for every call of a frame (each model caches its projection).
        """
        w = self.config.eq1_weights
        return sliced_scores(self.models, self.bounds(mid), x,
                             lambda m, xs: m.obs.log_c(xs, f, *w))

    # -- step 4 ----------------------------------------------------------------------------

    def model_scores(self, mid: np.ndarray, logc: np.ndarray) -> np.ndarray:
        """Step 4: (M,) log of each model's summed likelihood (-inf when it has no particle)."""
        b = self.bounds(mid)
        out = np.full(self.M, -np.inf)
        for k in range(self.M):
            if b[k + 1] > b[k]:
                out[k] = normalize_log_weights(logc[b[k]:b[k + 1]])[1]
        return out

    def estimate(self, k: int, x: torch.Tensor, mid: np.ndarray, logc: np.ndarray | None,
                 fallback_pose: np.ndarray | None = None, f: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Step 4: (pose (51,), mean latent (d,)): f_O^P of the likelihood-weighted mean
        latent of model k's particles (uniform weights when ``logc`` is None or vanishes).
        With the frame's feature ``f`` (F,), the mean latent is guarded first
        (``config.estimate_guard``, ``_mode_mean``), then, with ``config.refine_steps``,
        refined against the frame (``tracker.refine.refine_latent``).

        Particles at non-finite places are left out; without any, the mean is the model's
        mean training latent. A non-finite pose is replaced by ``fallback_pose`` (zeros when
        None).
        """
        b = self.bounds(mid)
        xs = x[b[k]:b[k + 1]].double().cpu().numpy()
        W = None if logc is None else normalize_log_weights(logc[b[k]:b[k + 1]])[0]
        if W is None:
            W = np.full(len(xs), 1.0 / max(len(xs), 1))
        ok = np.all(np.isfinite(xs), axis=1)
        if not ok.all():
            W = np.where(ok, W, 0.0)
            W = W / W.sum() if W.sum() > 0 else ok / max(ok.sum(), 1)
        xbar = (W[:, None] * np.where(ok[:, None], xs, 0.0)).sum(axis=0)
        c = self.config
        if not np.all(np.isfinite(xbar)) or len(xs) == 0:
            xbar = self.models[k].X_np.mean(axis=0)
        elif f is not None and logc is not None and np.ndim(f) == 1:
            if c.estimate_guard == "mode":
                xbar = self._mode_mean(k, xs[ok], W[ok], logc[b[k]:b[k + 1]][ok], xbar, f)
            if c.refine_steps:
                xbar = refine_latent(self.models[k].obs, xs[ok], W[ok], xbar, f, self.sigma[k],
                                     c.refine_steps, *c.eq1_weights, c.refine_prior)
        xt = torch.as_tensor(xbar[None], dtype=self.dtype, device=self.device)
        pose = _call(self.models[k].pred.pose_mean, xt, self.dtype).double().cpu().numpy()[0]
        if pose.shape != (POSE_DIM,) or not np.all(np.isfinite(pose)):
            pose = fallback_pose if fallback_pose is not None else np.zeros(POSE_DIM)
        return pose, xbar

    def _mode_mean(self, k: int, xs: np.ndarray, W: np.ndarray, logc: np.ndarray,
                   xbar: np.ndarray, f: np.ndarray) -> np.ndarray:
        """Step 4's guard (``config.estimate_guard="mode"``): ``xbar`` when Eq. 1 on the frame
        ``f`` is at least as high there as at model k's best particle (by ``logc``, the
        particles' log weights: a constant per model does not move the argmax), otherwise the
        ``W``-weighted mean of the particles within ``guard_radius`` diffusion units of that
        particle (itself included)."""
        best = xs[int(np.argmax(logc))]
        pts = torch.as_tensor(np.stack([xbar, best]), dtype=self.dtype, device=self.device)
        at_mean, at_best = self.models[k].obs.log_c(pts, f, *self.config.eq1_weights)
        if not at_best > at_mean:  # also when Eq. 1 is not finite at the best particle
            return xbar
        near = np.linalg.norm(xs - best, axis=1) <= self.config.guard_radius * self.sigma[k]
        w = np.where(near, W, 0.0)
        return w @ xs / w.sum() if w.sum() > 0 else best

    def action(self, k: int, xbar: np.ndarray) -> str:
        """The action of model k at latent xbar: the label of the training sample nearest to
        xbar (Euclidean, latent space). In a unified model (M1 / M2) that is the sample's
        action; in an independent bank with ``config.action_label="pose"`` (default) the
        action its pose shows (``ModelBank.pose_labels``: a synthesized path sample names the
        path end it is nearer to), with "model" the model's name (the paper's)."""
        m = self.models[k]
        if self.bank_kind == "independent" and self.config.action_label == "model":
            return m.name
        return str(sample_labels(m.X_np, m.pose_label, xbar[None])[0])

"""The multi-model particle filter (Sec. 4.1, 4.3; M5) and the baselines M1-M4: the loop.

Condensation over a model bank, NOTES.md "Tracking with multiple models", steps 1-5. As in
N. Chopin's *particles* (``SMC`` apart from ``FeynmanKac``), this module is only the loop: the
steps are those of the state-space model (``tracker.state_space``: spread, propagate, portal
moves, log weight, scores, estimate), the methods' differences are policies
(``tracker.policies``), and what a track keeps of each frame is collected
(``tracker.collectors``).

Decisions (NOTES.md **decide** points owned here)
------------------------------------------------
- Diffusion scale (Eq. 2). Eq. 2 is a unit Gaussian, but latent spaces have arbitrary scale:
  the standard deviation in model m is ``diffusion * scale_m``, isotropic, where ``scale_m`` is
  by default (``diffusion_scale="step"``) the median distance between consecutive training
  latents of m, i.e. how far one frame of motion moves in that space (robust to clip
  boundaries). ``"latent_spread"`` uses ``gpdm.latent_spread()`` (the per-dimension std of X,
  averaged over dimensions) and ``"dynamics_noise"`` ``gpdm.dynamics_noise()`` (the dynamics
  GP's noise standard deviation sigma_D).
- Threshold of step 5: relative, ``c_i < prune_ratio * max_j c_j`` (default 1e-3), because
  absolute likelihoods depend on the feature normalization; removed particles are re-drawn
  from the survivors (plain resampling of the truncated weights), never spread
  (``policies.Pruning``; M3 / M4: relative to the selected model's best particle).
- Portal target: the particle is put exactly at the portal's target latent (the latent point
  in n of the corresponding path pose, see motion/bank.py); diffusion at the next frame moves
  it on. Only M4 / M5 use portals; the candidate test runs on the particles after diffusion.
- Evidence jumps (``jump_share``, default 0.2 in the last selected model; 0: the paper's
  dynamics alone): after step 2's moves, a share of the particles (of the last selected
  model, or of every model) jumps to training latents of its
  own model drawn by Eq. 1 on the frame (``BankStateSpace.evidence_jumps``), a data-driven
  proposal that is part of the transition model, so step 3's weights stay Eq. 1. Not with a
  tracked heading: a jump to the best pose at a wrong heading explains that heading, and the
  heading filter then never leaves it (the heading tests' subject led astray by 180 degrees
  stayed 98 degrees off with jumps, 0.2 without).
- Lost track: a frame whose raw feature is non-finite or all zero (occlusion, an empty hull)
  carries no observation: the particles are re-spread, the frame is flagged (``respread``,
  ``observed = False``), every particle gets the uninformative log c = 0 (so the model scores
  are the log particle counts and the next resampling is uniform), and the selected model and
  the pose of the previous frame are held (at frame 0: the model with most particles and its
  mean latent). A frame with an observation where every weight vanishes (non-finite
  predictions) re-spreads and weights the spread particles; if they vanish too the frame is
  treated as unobserved. Nothing produces NaN; -inf appears only as the log score of a model
  without particles and the log c of a particle that cannot be resampled.
- M5: particles in all models at once, portals. By default (``model_mass="markov"``,
  ``policies.MarkovModelMass``) each model keeps its own mass under a Markov switching prior
  and at least a floor of particles, resampled within the model; step 4 selects the model of
  largest mass and, with ``estimate="mixture"``, averages the models' poses by their masses.
  With ``model_mass="global"`` (the paper's) resampling is global over all models, so the
  models' particle counts follow their likelihood mass.
- M4 (paths, switching): after every frame's selection the next resampling draws only from
  the selected model's particles (``policies.SingleModelRestriction``), so all particles live
  in one model; in between, particles near portals still hop individually (step 2) and are
  weighted in their new model, and the filter switches when the hopped particles' summed
  likelihood exceeds that of those left in the current model. At frame 0 (and after a
  re-spread) particles are spread over all models, and the model of the best particle is
  selected (``policies.CommitFromFreshSpread``).
- M3 (independent models, no paths, switching): all particles in the current model, no
  portals, and the switch test by re-spreading (``policies.SwitchTest``).
- M1 / M2: one filter in the single model of a ``unified`` / ``topological`` bank (no portals);
  the selected action is the action label of the training sample nearest (Euclidean, latent
  space) to the weighted mean latent. For M3-M5 the selected action is the selected model's
  name.
- Batched: the particles are kept sorted by model, so each model's particles are one
  contiguous slice; per frame and model, one ``dynamics_mean`` call over the distinct
  resampled ancestors (copies share their drift), one ``torch.cdist`` to the training latents
  for the portal test (``variance`` only for the candidates), and one fused Eq. 1 evaluation
  (``tracker.likelihood.ModelLikelihood``: one kernel and one triangular solve give both the
  variance and the feature distance, without forming the (P, F) predicted features);
  resampling, pruning and scores run over the concatenated particles of all models. The
  portal targets' variances are computed once at set-up.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from hulltrack.motion.threads import torch_threads
from hulltrack.tracker.collectors import Collector, EstimateCollector, ParticleCollector
from hulltrack.tracker.config import TrackerConfig
from hulltrack.tracker.heading import HeadingSearch
from hulltrack.tracker.likelihood import normalize_log_weights, observation_ok
from hulltrack.tracker.methods import METHODS
from hulltrack.tracker.policies import OracleSelection, policies_for
from hulltrack.tracker.protocols import BankLike
from hulltrack.tracker.result import FrameEstimate, TrackResult
from hulltrack.tracker.state_space import BankStateSpace

__all__ = ["MultiModelFilter", "track"]


class MultiModelFilter:
    """Condensation over a model bank, one frame at a time (the module docstring).

    Parameters
    ----------
    bank : ModelBank (motion/bank.py) or anything ``tracker.protocols.BankLike``.
    method : "M1" | "M2" | "M3" | "M4" | "M5"
    config : TrackerConfig
    seed : int or numpy Generator

    Attributes
    ----------
    ssm : BankStateSpace, the steps; ``models``, ``M``, ``d``, ``feature_dim`` are its.
    policies : the method's policies (``tracker.policies``), new at every ``reset``.
    x, mid, logw_next : the particles of the last frame and the next resampling's weights.
    """

    def __init__(self, bank: BankLike, method: str = "M5",
                 config: TrackerConfig | None = None,
                 seed: int | np.random.Generator = 0,
                 oracle: np.ndarray | None = None) -> None:
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}; one of {sorted(METHODS)}")
        self.spec = METHODS[method]
        if bank.kind != self.spec.bank_kind:
            raise ValueError(f"method {method} runs on a {self.spec.bank_kind!r} bank, got a "
                             f"{bank.kind!r} bank")
        self.method = method
        self.config = config if config is not None else TrackerConfig()
        self.ssm = BankStateSpace(bank, self.config, portals=self.spec.portals)
        self.models, self.M, self.d = self.ssm.models, self.ssm.M, self.ssm.d
        self.feature_dim = self.ssm.feature_dim
        self.P = self.config.n_particles
        self.heading = (HeadingSearch(bank.normalize, bank.raw_feature_dim,
                                      self.config.heading_window, self.config.heading_jump,
                                      w_v=self.config.eq1_weights[0],
                                      w_o=self.config.eq1_weights[1])
                        if self.config.heading == "track" else None)
        self.oracle = None if oracle is None else np.asarray(oracle, dtype=np.int64)
        if self.oracle is not None and np.any(self.oracle >= self.M):
            raise ValueError(f"oracle model indices must be < {self.M} (-1: no model)")
        self.reset(seed)

    def reset(self, seed: int | np.random.Generator = 0) -> None:
        """Start a new track (the next ``step`` spreads the particles)."""
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.t = 0
        self.x: torch.Tensor | None = None
        self.mid = np.zeros(0, dtype=np.int64)
        self.logw_next: np.ndarray | None = None
        self.mass_logw_next: np.ndarray | None = None  # the masses' (``mass_evidence``)
        self._jumped: np.ndarray | None = None  # this frame's evidence jumps, (P,) bool
        self.selected = -1
        self.last_pose: np.ndarray | None = None
        self.last_latent: np.ndarray | None = None
        self.policies = policies_for(self.spec, self.config, self.oracle, n_models=self.M)
        self.last_heading = np.nan
        if self.heading is not None:
            self.heading.reset()

    def _observation(self, feature: np.ndarray | None) -> np.ndarray | None:
        if feature is None:
            return None
        f = np.asarray(feature, dtype=np.float64)
        f = f.reshape(-1) if f.ndim < 2 else f  # (S, F): candidates (``tracker.heading``)
        if f.shape[-1] != self.feature_dim:
            raise ValueError(f"frame {self.t}: feature of {f.shape[-1]} values, the bank's "
                             f"models predict {self.feature_dim}")
        return f if np.all(np.isfinite(f)) else None

    def _particles(
        self, f: np.ndarray | None,
    ) -> tuple[torch.Tensor, np.ndarray, np.ndarray, bool]:
        """Steps 1-3 of one frame: (x, mid, logc, respread); logc all -inf without ``f``.

        With ``MarkovModelMass`` (M5's default), log c includes each particle's prior
        log(pi_pred_k / n_k), so that sums over a model are its posterior mass.
        """
        x, mid, logc, respread = self._steps(f)
        mass = self.policies.mass
        if mass is not None:
            if respread or self.x is None:
                mass.reset()
            logc = logc + mass.log_prior(mid)
        return x, mid, logc, respread

    def _steps(
        self, f: np.ndarray | None,
    ) -> tuple[torch.Tensor, np.ndarray, np.ndarray, bool]:
        ssm, rng, switch = self.ssm, self.rng, self.policies.switch
        self._jumped = None
        held = None
        if isinstance(self.policies.selection, OracleSelection):
            self.policies.selection.t = self.t
            held = self.policies.selection.model_at(self.t)
        if f is None:
            if switch is not None:
                switch.forget()
            x, mid = ssm.spread(self.P, rng)
            return x, mid, np.full(self.P, -np.inf), True  # no evidence (uninformative later)
        if held is not None and (self.x is None or np.any(self.mid != held)):
            x, mid = ssm.spread(self.P, rng, only=held)  # the true action changed
        elif self.x is None:
            x, mid = ssm.spread(self.P, rng)
        else:
            counts = (None if self.policies.mass is None
                      else self.policies.mass.allocate(self.mass_logw_next, self.mid))
            x, mid = ssm.propagate(self.x, self.mid, self.logw_next, rng, counts=counts)
            if ssm.portals and held is None:
                x, mid = ssm.portal_moves(x, mid, rng, f)
            if self.config.jump_share > 0 and self.heading is None:
                only = (self.selected if self.config.jump_models == "selected"
                        and self.selected >= 0 else None)
                x, self._jumped = ssm.evidence_jumps(x, mid, f, rng, only=only)
        logc = self._log_weight(x, mid, f)
        if not np.isfinite(logc).any():
            if switch is not None:
                switch.forget()
            x, mid = ssm.spread(self.P, rng)
            return x, mid, self._log_weight(x, mid, f), True
        if switch is not None and switch.applies(mid):
            self._jumped = None  # the switch test redraws particles
            x, mid, logc = switch(ssm, rng, x, mid, logc, f)
            if self.heading is not None:  # the heading's scores of the switched particles
                logc = self._log_weight(x, mid, f)
        return x, mid, logc, False

    def _log_weight(self, x: torch.Tensor, mid: np.ndarray, f: np.ndarray) -> np.ndarray:
        """Step 3; with a tracked heading the heading filter's (``tracker.heading``), which
        keeps every particle's scores of all turns for the heading update."""
        if self.heading is not None and f.ndim == 2:
            return self.heading.log_weight(self.models, self.ssm.bounds(mid), x)
        return self.ssm.log_weight(x, mid, f)

    def _mixture_pose(self, sel: int, pose: np.ndarray, share: np.ndarray, x: torch.Tensor,
                      mid: np.ndarray, logc: np.ndarray, f: np.ndarray | None) -> np.ndarray:
        """Step 4 with ``estimate="mixture"``: the models' poses averaged by their score
        shares (Bayesian model averaging; a model below 1e-3 of the mass is left out)."""
        total, acc = share[sel], share[sel] * pose
        for k in np.flatnonzero(share > 1e-3):
            if k == sel or not np.any(mid == k):
                continue
            pk, _ = self.ssm.estimate(int(k), x, mid, logc, fallback_pose=pose, f=f)
            total, acc = total + share[k], acc + share[k] * pk
        return acc / total

    def step(self, feature: np.ndarray | None) -> FrameEstimate:
        """One frame: ``feature`` (F,) in the bank's normalized units, or None for a frame
        without observation (call ``observation_ok`` on the raw feature to decide)."""
        f = self._observation(feature)
        x, mid, logc, respread = self._particles(f)
        counts = np.bincount(mid, minlength=self.M)
        evidence = bool(np.isfinite(logc).any())
        if not evidence:
            # no usable likelihood: uninformative log c = 0 for every particle, so the scores
            # are the log particle counts and the next resampling is uniform
            logc = np.zeros(self.P)
            if self.policies.mass is not None:
                logc = self.policies.mass.log_prior(mid)
        mass_logc = logc
        if (evidence and self.policies.mass is not None and self._jumped is not None
                and self.config.mass_evidence == "unjumped"):
            mass_logc = self.policies.mass.evidence_weights(logc, mid, self._jumped)
        scores = self.ssm.model_scores(mid, mass_logc)
        if evidence:
            share, _ = normalize_log_weights(scores)
            sel = self.policies.selection.select(scores, mid, logc,
                                                 fresh=self.x is None or respread)
        else:
            share = counts / counts.sum()
            sel = self.selected if self.selected >= 0 else int(np.argmax(counts))
        if evidence or self.last_pose is None:
            fe = f if evidence and f is not None and f.ndim == 1 else None
            pose, xbar = self.ssm.estimate(sel, x, mid, logc, fallback_pose=self.last_pose, f=fe)
            if self.config.estimate == "mixture" and evidence and self.M > 1:
                pose = self._mixture_pose(sel, pose, share, x, mid, logc, fe)
        else:  # no evidence: hold the previous estimate
            pose, xbar = self.last_pose, self.last_latent
        heading = self.last_heading
        if self.heading is not None:  # a re-spread keeps the heading belief (tracker.heading)
            if evidence and f is not None and f.ndim == 2:
                heading = self.heading.update(logc)
            else:
                heading = self.heading.coast()
        self.last_heading = heading
        switched = self.selected >= 0 and sel != self.selected
        self.logw_next = self.policies.next_log_weights(logc, mid, sel, evidence)
        self.mass_logw_next = (self.logw_next if mass_logc is logc else
                               self.policies.next_log_weights(mass_logc, mid, sel, evidence))
        self.x, self.mid = x, mid
        self.selected, self.last_pose, self.last_latent = sel, pose, xbar
        self.t += 1
        return FrameEstimate(
            pose=pose, latent_mean=np.asarray(xbar, dtype=np.float64), selected=sel,
            selected_action=self.ssm.action(sel, xbar), counts=counts, log_scores=scores,
            score_share=np.asarray(share, dtype=np.float64), respread=respread,
            observed=f is not None, switched=bool(switched),
            particles=x.detach().cpu().numpy().astype(np.float32), particle_model=mid,
            particle_logc=logc.astype(np.float32), heading=float(heading),
        )


def track(
    bank: BankLike,
    features_raw: np.ndarray,
    method: str = "M5",
    config: TrackerConfig | None = None,
    seed: int = 0,
    progress: Callable[[int, int], Any] | None = None,
    keep_particles: bool = False,
    collectors: Sequence[Collector] = (),
    oracle: Sequence[int] | None = None,
) -> TrackResult:
    """Track a sequence of raw features with a model bank (M1-M5).

    Parameters
    ----------
    bank : ModelBank
    features_raw : (T, F) raw per-frame features (normalized here by ``bank.normalize``); a
        frame that is non-finite or all zero has no observation (re-spread, flagged).
    method : "M1" | "M2" | "M3" | "M4" | "M5"
    config : TrackerConfig (default: the paper's settings)
    seed : same seed, same track
    progress : optional ``progress(frames_done, n_frames)`` callback
    keep_particles : keep every frame's particles (T, P, d), their model (T, P) and log
        likelihood (T, P) in the result, for logging
    collectors : further ``tracker.collectors.Collector`` s that see every frame's estimate
    oracle : (T,) the true action's model index per frame (-1: the action has no model): the
        oracle-selection track of the error budget (``tracker.policies.OracleSelection``)

    Returns
    -------
    TrackResult
    """
    F = np.asarray(features_raw, dtype=np.float64)
    if F.ndim != 2 or len(F) == 0:
        raise ValueError(f"features must be (T, F) with T >= 1, got {F.shape}")
    if oracle is not None and len(oracle) != len(F):
        raise ValueError(f"oracle has {len(oracle)} frames, the features {len(F)}")
    if F.shape[1] != bank.raw_feature_dim:
        raise ValueError(f"features have {F.shape[1]} values per frame, the bank was trained "
                         f"on {bank.raw_feature_dim}")
    flt = MultiModelFilter(bank, method, config, seed, oracle=oracle)
    ok = np.array([observation_ok(row) for row in F])
    Fn = None  # with a tracked heading only the turned candidates are normalized, per frame
    if flt.heading is None:
        Fn = np.zeros((len(F), flt.feature_dim))
        if ok.any():
            Fok = np.asarray(bank.normalize(F[ok]), dtype=np.float64)
            if Fok.shape[1] != flt.feature_dim:
                raise ValueError(f"features have {Fok.shape[1]} values per frame after "
                                 f"normalization, the bank's models predict {flt.feature_dim}")
            Fn[ok] = Fok
    T = len(F)
    kept = [EstimateCollector(T, flt.M, flt.d)]
    if keep_particles:
        kept.append(ParticleCollector(T, flt.P, flt.d))
    everyone = [*kept, *collectors]
    with torch_threads(flt.config.num_threads):
        for t in range(T):
            if not ok[t]:
                e = flt.step(None)
            elif Fn is None:  # the frame turned by each candidate heading
                e = flt.step(flt.heading.candidates(F[t]))
            else:
                e = flt.step(Fn[t])
            for c in everyone:
                c.collect(t, e)
            if progress is not None:
                progress(t + 1, T)
    fields = {k: v for c in kept for k, v in c.fields().items()}
    return TrackResult(method=method, seed=int(seed), model_names=[m.name for m in flt.models],
                       actions=list(bank.actions), config=flt.config.to_dict(), **fields)

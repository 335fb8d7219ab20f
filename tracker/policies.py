"""The differences between M1-M5 as small policy objects used by the loop (``tracker.smc``).

The state-space model (``tracker.state_space``) is the same for every method; what differs is

- which model is selected at a frame with evidence (``ArgmaxScore``; M3 / M4:
  ``CommitFromFreshSpread``),
- whether the next resampling draws from the selected model only (``SingleModelRestriction``,
  M3 / M4),
- whether M3's switch test runs (``SwitchTest``),
- and pruning (step 5, ``Pruning``, every method unless ``prune_ratio = 0``),
- how M5 holds its belief over the models (``MarkovModelMass``, ``model_mass="markov"``).

``policies_for(spec, config)`` builds a method's set. Only ``SwitchTest`` keeps state (its
reference of recent fits), so the loop builds a new set for every track.
"""

from __future__ import annotations

import itertools
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch

from hulltrack.tracker.config import TrackerConfig
from hulltrack.tracker.likelihood import normalize_log_weights
from hulltrack.tracker.methods import MethodSpec
from hulltrack.tracker.state_space import BankStateSpace, model_bounds

__all__ = [
    "ArgmaxScore",
    "CommitFromFreshSpread",
    "EqualCountScore",
    "MarkovModelMass",
    "OracleSelection",
    "Policies",
    "Pruning",
    "SingleModelRestriction",
    "SwitchTest",
    "policies_for",
]


class ArgmaxScore:
    """Step 4: the model with the largest score (summed likelihood) is selected."""

    def select(self, scores: np.ndarray, mid: np.ndarray, logc: np.ndarray,
               fresh: bool) -> int:
        """The selected model at a frame with evidence; ``fresh``: the particles come from a
        spread (frame 0 or a re-spread)."""
        return int(np.argmax(scores))


class CommitFromFreshSpread(ArgmaxScore):
    """M3 / M4: committing all particles to one model from a fresh spread, the model is
    judged by its best particle, since a spread's summed score favours the model whose samples
    cover more of the latent space, not the one that fits. Otherwise ``ArgmaxScore``."""

    def select(self, scores: np.ndarray, mid: np.ndarray, logc: np.ndarray,
               fresh: bool) -> int:
        sel = super().select(scores, mid, logc, fresh)
        if fresh:
            sel = int(mid[int(np.argmax(logc))])
        return sel


class EqualCountScore(CommitFromFreshSpread):
    """M4 with ``switch_score="equal"``: the models are compared by the summed likelihood of
    their n best particles, n the smallest non-empty particle count. In M4 all particles but
    the few that hopped through a portal sit in the selected model, so step 4's summed score
    compares a handful with hundreds and never lets the hopped ones win, however well they
    fit (issue 11 §5). From a fresh spread, as ``CommitFromFreshSpread``."""

    def select(self, scores: np.ndarray, mid: np.ndarray, logc: np.ndarray,
               fresh: bool) -> int:
        if fresh:
            return super().select(scores, mid, logc, fresh)
        counts = np.bincount(mid, minlength=len(scores))
        n = int(counts[counts > 0].min())
        equal = np.full(len(scores), -np.inf)
        for k in np.flatnonzero(counts):  # over the few models, not the particles
            best = np.sort(logc[mid == k])[-n:]
            equal[k] = normalize_log_weights(best)[1]
        return int(np.argmax(equal))


class OracleSelection(ArgmaxScore):
    """The error budget's oracle-selection track (issue 11 §1): the true action's model is
    selected at every frame that has one (``hold[t] >= 0``), and the next resampling draws
    only from it, so the track measures tracking within the right model apart from choosing
    it. A frame whose action has no model (``hold[t] = -1``) is selected by ``ArgmaxScore``.
    """

    def __init__(self, hold: np.ndarray) -> None:
        self.hold = np.asarray(hold, dtype=np.int64)
        self.t = 0

    def model_at(self, t: int) -> int | None:
        """The held model of frame t (None: no model for that frame's action)."""
        k = int(self.hold[t]) if t < len(self.hold) else -1
        return k if k >= 0 else None

    def select(self, scores: np.ndarray, mid: np.ndarray, logc: np.ndarray,
               fresh: bool) -> int:
        k = self.model_at(self.t)
        return super().select(scores, mid, logc, fresh) if k is None else k


class SingleModelRestriction:
    """M3 / M4: the next resampling draws only from the selected model's particles, so all
    particles live in one model (M4's portal hops leave it between resamplings)."""

    def __call__(self, logw: np.ndarray, mid: np.ndarray, selected: int) -> None:
        """Remove (log weight -inf, in place) the particles outside ``selected``."""
        logw[mid != selected] = -np.inf


class MarkovModelMass:
    """M5 with ``model_mass="markov"``: every model keeps its own mass and its own particles.

    The paper's M5 resamples all particles at once, so a model's particle count is its share
    of the likelihood mass, and a model that loses its particles at a frame has none left to
    show that the subject changed action: it can come back only through portal hops, and a
    handful of hopped particles then decide the selection (the "portal ping-pong" of issue 11
    §5). Here, as in a jump-Markov (multiple-model) particle filter, the belief over the models
    is carried apart from the particles:

    - prediction: pi_pred = (1 - r) pi + r (1 - pi) / (M - 1), a Markov switching prior with
      rate r = ``switch_rate`` per frame, which bounds every mass below by about r / (M - 1);
    - allocation: each model gets ceil(min_share P / M) particles, the rest in proportion to
      its mass pi, resampled within the model by its own weights (``BankStateSpace.propagate``);
    - weighting: a particle of model k carries the prior log(pi_pred_k / n_k), n_k the model's
      particle count after the portal moves, so the weighted sum over a model's particles is
      pi_pred_k times its mean likelihood (its filter's evidence), and step 4's score, the
      log of that sum, is the model's log posterior mass, whatever its particle count.

    Portal hops then move particles (places in the latent space of the other model) without
    moving mass. The policy keeps the masses between frames; ``reset`` forgets them (a
    spread).
    """

    def __init__(self, n_models: int, n_particles: int, rate: float, min_share: float) -> None:
        self.M = n_models
        self.P = n_particles
        self.rate = rate if n_models > 1 else 0.0
        self.floor = min(int(np.ceil(min_share * n_particles / n_models)),
                         n_particles // n_models)
        self.log_pred = np.full(n_models, -np.log(n_models))

    def reset(self) -> None:
        """Even masses (after a spread)."""
        self.log_pred = np.full(self.M, -np.log(self.M))

    def allocate(self, logw: np.ndarray, mid: np.ndarray) -> np.ndarray:
        """(M,) particle counts of the next frame from the last frame's log weights ``logw``
        (prior + log c, pruned): the masses are predicted by the switching prior and the
        counts follow them above the floor (largest remainders)."""
        b = model_bounds(mid, self.M)
        logm = np.array([normalize_log_weights(logw[b[k]:b[k + 1]])[1] for k in range(self.M)])
        pi, _ = normalize_log_weights(logm)
        if pi is None:
            pi = np.full(self.M, 1.0 / self.M)
        post = pi
        if self.M > 1:
            pi = (1.0 - self.rate) * pi + self.rate * (1.0 - pi) / (self.M - 1)
        self.log_pred = np.log(pi)
        # the counts follow the updated masses (the prior only lends the weights): in a
        # steady action the selected model keeps all but the floors, as M4 keeps all
        free = self.P - self.floor * self.M
        share = free * post
        counts = self.floor + np.floor(share).astype(np.int64)
        rest = self.P - int(counts.sum())
        if rest > 0:  # largest remainders, ties to the lower index: deterministic
            counts[np.argsort(-(share - np.floor(share)), kind="stable")[:rest]] += 1
        return counts

    @staticmethod
    def evidence_weights(logc: np.ndarray, mid: np.ndarray, jumped: np.ndarray) -> np.ndarray:
        """(P,) the log weights whose sum over each model is its mass estimated from the
        particles that did not take an evidence jump (``TrackerConfig.mass_evidence``): a
        jumped particle gets -inf, an unjumped one log c + log(n_k / u_k), n_k the model's
        particles and u_k its unjumped ones. A model whose particles all jumped, or none,
        keeps its weights."""
        m = int(mid.max(initial=-1)) + 1
        n = np.bincount(mid, minlength=m)
        u = np.bincount(mid[~jumped], minlength=m)
        both = (u > 0) & (u < n)
        adjust = np.zeros(m)
        adjust[both] = np.log(n[both] / u[both])
        out = np.array(logc, dtype=np.float64, copy=True)
        out[both[mid] & jumped] = -np.inf
        keep = both[mid] & ~jumped
        out[keep] += adjust[mid[keep]]
        return out

    def log_prior(self, mid: np.ndarray) -> np.ndarray:
        """(P,) log(pi_pred_k / n_k) of every particle, k its model, n_k its model's count."""
        n = np.bincount(mid, minlength=self.M).astype(np.float64)
        with np.errstate(divide="ignore"):
            per = self.log_pred - np.log(n)
        return per[mid]


@dataclass(frozen=True)
class Pruning:
    """Step 5: particles whose likelihood is below ``ratio`` times that of the best particle
    that may be resampled are removed (weight 0), and replaced by draws from the survivors at
    the next resampling, so the particle count stays fixed. Relative, because absolute
    likelihoods depend on the feature normalization."""

    ratio: float
    per_model: bool = False

    def __call__(self, logw: np.ndarray, mid: np.ndarray | None = None) -> None:
        """Remove (log weight -inf, in place) the particles below the threshold: relative to
        the best particle overall, or (``per_model``, with the sorted ``mid``) to the best of
        the particle's own model, which keeps every model's best particles (each model's
        mass is carried apart, ``MarkovModelMass``)."""
        if not self.per_model or mid is None:
            logw[logw < np.max(logw) + np.log(self.ratio)] = -np.inf
            return
        b = model_bounds(mid, int(mid.max(initial=-1)) + 1)
        for lo, hi in itertools.pairwise(b):
            if hi > lo:
                seg = logw[lo:hi]
                seg[seg < np.max(seg) + np.log(self.ratio)] = -np.inf


class SwitchTest:
    """M3 (independent models, no paths, switching): re-spread into all models when the
    current model's best particle degrades, and at least every ``window`` frames.

    Scale-free: let D_t = -max_i log c_{t,i} (the best particle's dissimilarity,
    w_v s^2 + w_o d^2). When D_t > ``ratio`` x the median of D over the last ``window`` frames
    of this model that did not trigger the test (at least 3 of them), P fresh particles are
    spread over all models and weighted; if the best fresh particle beats the best current
    one (a fresh spread is not concentrated, so its summed score would be biased against it),
    the filter takes the fresh particles of that particle's model (the others get c = 0),
    otherwise it keeps its own and tests again at the next degraded frame (a failed test does
    not raise the reference, so a persistently worse fit keeps being tested). The routine test
    every ``window`` frames challenges a model chosen wrongly at the start, whose fit never
    degrades relative to itself.
    """

    def __init__(self, ratio: float, window: int) -> None:
        self.ratio = ratio
        self.window = window
        self.history: deque[float] = deque(maxlen=window)
        self.since_test = 0

    def forget(self) -> None:
        """Drop the reference (after a re-spread: the fits before it are of other particles)."""
        self.history.clear()

    @staticmethod
    def applies(mid: np.ndarray) -> bool:
        """The test runs while all particles are in one model."""
        return len(np.unique(mid)) == 1

    def __call__(self, ssm: BankStateSpace, rng: np.random.Generator, x: torch.Tensor,
                 mid: np.ndarray, logc: np.ndarray,
                 f: np.ndarray) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
        """The frame's particles (x, mid, logc): the kept ones, or the winning fresh spread."""
        D = -float(np.max(logc))
        h = self.history
        self.since_test += 1
        degraded = len(h) >= 3 and D > self.ratio * float(np.median(h))
        if degraded or self.since_test >= self.window:
            self.since_test = 0
            x2, mid2 = ssm.spread(len(mid), rng)
            logc2 = ssm.log_weight(x2, mid2, f)
            # judged by the best particle: a fresh spread is not concentrated, so its summed
            # likelihood is biased against it, while its best particle is a fair sample
            if np.isfinite(logc2).any() and np.max(logc2) > np.max(logc):
                h.clear()
                best = mid2[int(np.argmax(logc2))]
                logc2 = np.where(mid2 == best, logc2, -np.inf)  # keep the winner's particles
                return x2, mid2, logc2
            if not degraded:  # a routine test that failed: the frame is a normal one
                h.append(D)
            return x, mid, logc  # a failed test on a degraded frame leaves the reference
        h.append(D)
        return x, mid, logc


@dataclass
class Policies:
    """One method's policies (``policies_for``); None: the method does without."""

    selection: ArgmaxScore
    restriction: SingleModelRestriction | None
    pruning: Pruning | None
    switch: SwitchTest | None
    mass: MarkovModelMass | None = None

    def next_log_weights(self, logc: np.ndarray, mid: np.ndarray, selected: int,
                         evidence: bool) -> np.ndarray:
        """Step 5 and the restriction: the log weights of the next resampling."""
        logw = logc.copy()
        if evidence:
            if self.restriction is not None:
                self.restriction(logw, mid, selected)
            if self.pruning is not None:  # relative to the best particle that may be resampled
                self.pruning(logw, mid)
        return logw


def policies_for(spec: MethodSpec, config: TrackerConfig,
                 oracle: np.ndarray | None = None, n_models: int = 1) -> Policies:
    """The policies of method ``spec`` with ``config``'s parameters (fresh state).

    ``oracle``: (T,) the true action's model index per frame (-1: none): the oracle-selection
    track (``OracleSelection``), which holds the particles in that model, without M3's
    switch test. ``n_models``: the bank's model count (M5's ``MarkovModelMass``).
    """
    if oracle is not None:
        return Policies(selection=OracleSelection(oracle), restriction=SingleModelRestriction(),
                        pruning=Pruning(config.prune_ratio) if config.prune_ratio > 0 else None,
                        switch=None)
    if spec.single_model and spec.portals and config.switch_score == "equal":
        selection: ArgmaxScore = EqualCountScore()
    elif spec.single_model:
        selection = CommitFromFreshSpread()
    else:
        selection = ArgmaxScore()
    markov = (spec.portals and not spec.single_model and config.model_mass == "markov"
              and n_models > 1)
    return Policies(
        selection=selection,
        restriction=SingleModelRestriction() if spec.single_model else None,
        pruning=Pruning(config.prune_ratio, per_model=markov) if config.prune_ratio > 0
        else None,
        switch=SwitchTest(config.switch_ratio, config.switch_window)
        if spec.respread_switch else None,
        mass=MarkovModelMass(n_models, config.n_particles, config.switch_rate, config.min_share)
        if markov else None,
    )

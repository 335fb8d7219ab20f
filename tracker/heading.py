"""The subject's heading, tracked through the volume descriptor's azimuth bins (issue 12 §3).

A subject turned about the vertical axis by a whole number of azimuth divisions (10 degrees
of the paper's 36) has the cyclically shifted volume descriptor
(``descriptors.volume.azimuth_shifts``), and the poses of a bank are heading-free. So the
heading is not a dimension of the latent space: it is a discrete state s of 36 divisions with
its own filter beside the particles (a hidden Markov model, forward algorithm):

    predict   pi_t^-(s) = sum_s' K(s - s') pi_{t-1}(s')
    weight    log c_i   = max_{s in W_t} log c_i(s)                    (Eq. 1 on turned hulls)
    update    pi_t(s)  ∝ pi_t^-(s) sum_i w_i c_i(s)

where c_i(s) is Eq. 1 of particle i against the hull turned by s, w_i the particle's prior
weight (uniform after resampling; M5's model mass pi_k / n_k), and W_t the candidate turns:
the divisions within ``window`` of the last update's mode, plus every division the prediction
still holds at least ``HELD`` times the mode's probability (a second hypothesis); every
division at the first frame. The frame's heading is the mode of pi_t.

Why a filter and not the last frame's best turn (the earlier design): a walking hull looks
much alike from the front and from the back, so the scores over the 36 turns have a second
peak 180 degrees from the first, and a windowed search that once stands on the wrong peak
never looks at the right one again. Two ways in were measured (CMU 35 walk/jog bank, M5):
- led astray: CMU 09_12 at world placement walks out of the carving volume while it turns
  (the hull touches the volume's boundary on 19 frames, 101-157); the heading drifts off by a
  few degrees a frame and ends 180 degrees out (frame 141 on), and the true heading then
  scores 1.5-3 nats above the window's on every one of the last 30 frames;
- started wrong: the first frame's search of all 36 turns compares each model at its own
  best turn, and on CMU 07_01 (treadmill and world) the jog model seen from the back beats the
  walk model seen from the front (by 1.3 nats at frame 0; the walk model prefers the true
  heading by 1-2 nats a frame throughout, the jog model the mirror by about 1), and the
  selected model's evidence kept the mirror: 173 degrees off on every frame.
The filter scores all 36 turns every frame, its kernel K allows a jump anywhere with a small
probability, it keeps a second hypothesis among the candidates while the evidence has not
ruled it out, and its evidence is every model's (weighted by the model masses), not only the
selected one's.

Decisions
---------
- Transition K: a turn of up to ``window`` divisions a frame, uniformly (default 2: up to 20
  degrees a frame, 600 degrees/s at 30 fps, well above a turning person's), with probability
  1 - ``jump``, else any division (``TrackerConfig.heading_jump``, default 1e-3: a wrong
  heading is left after about log(36 / jump) ~ 10 nats of contrary evidence, a few frames of a
  walking hull's front/back margin; 1e-2 tracked the same). ``HELD`` = 1e-2 (1e-3: within
  1.4 mm). Both chosen on clips that are not 09_12 (the issue's test clip): CMU 07_01, 02_01,
  and walks made to turn (07_03 on a circle, 08_04 with a U-turn, 02_02 swaying), README
  "Turning subjects".
- The particles take their best candidate turn (pose and heading are not separated by the
  filter: weighting them by the heading marginal sum_s pi^-(s) c_i(s) instead was 4-10 mm
  worse on four of those clips).
- One kernel solve a model and frame: the (P, 36) scores that weight the particles are the
  heading's evidence too.
- A frame without evidence (re-spread, empty hull) only predicts: the heading is continuous
  even when the pose is lost, so a re-spread keeps the heading belief (diffused by K), and
  the held heading is reported.
- Reported: the mode, refined to a fraction of a division by the parabola through its
  neighbours' log posterior, in degrees counter-clockwise about +z, in [-180, 180), relative
  to the heading of the bank's training captures (treadmill placement faces them one way).
- Shape contexts come from one view: a turn changes the silhouette, not a shift of it, so
  the heading cannot be read off them this way; ``heading="track"`` needs a volume bank.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from scipy.special import logsumexp

from hulltrack.descriptors.volume import N_AZIMUTH, VOLUME_DIM, azimuth_shifts
from hulltrack.tracker.likelihood import sliced_scores

__all__ = ["HELD", "HeadingSearch", "turn_kernel"]

HELD = 1e-2
"""A turn stays a candidate while its predicted probability is at least this times the mode's."""


def turn_kernel(window: int, jump: float, n_azimuth: int = N_AZIMUTH) -> np.ndarray:
    """(n,) log K(d), d = 0..n-1 divisions (cyclic): the heading filter's transition.

    K(d) = (1 - jump) / (2 window + 1) for |d| <= window (cyclically), plus jump / n
    everywhere; sums to one.
    """
    d = np.arange(n_azimuth)
    near = np.minimum(d, n_azimuth - d) <= window
    k = (1.0 - jump) * near / near.sum() + jump / n_azimuth
    with np.errstate(divide="ignore"):  # jump = 0: no turn beyond the window, log 0 = -inf
        return np.log(k)


class HeadingSearch:
    """The heading filter of one track (module docstring).

    Parameters
    ----------
    normalize : the bank's raw -> normalized feature map (``ModelBank.normalize``).
    feature_dim : the bank's feature dimension (must be the volume descriptor's).
    window : the largest turn a frame, in azimuth divisions (the candidates' half width).
    jump : probability a frame that the heading is anywhere (the filter's way out of a
        wrong, e.g. front/back mirrored, heading).
    w_v, w_o : the weights of Eq. 1.
    """

    def __init__(self, normalize: Callable[[np.ndarray], np.ndarray], feature_dim: int,
                 window: int = 2, jump: float = 1e-3, n_azimuth: int = N_AZIMUTH,
                 w_v: float = 0.5, w_o: float = 0.5) -> None:
        if feature_dim != VOLUME_DIM:
            raise ValueError(f"a tracked heading needs volume descriptors ({VOLUME_DIM} values "
                             f"a frame); this bank's features have {feature_dim} (shape "
                             "contexts come from one view, see tracker.heading)")
        if not 0 <= window < n_azimuth // 2:
            raise ValueError(f"heading_window must be in [0, {n_azimuth // 2}), got {window}")
        if not 0 <= jump < 1:
            raise ValueError(f"heading_jump must be in [0, 1), got {jump}")
        self.normalize = normalize
        self.window = window
        self.n_azimuth = n_azimuth
        self.w_v, self.w_o = w_v, w_o
        self.log_kernel = turn_kernel(window, jump, n_azimuth)
        # K as a circulant matrix: log K[s, s'] = log K(s - s')
        d = (np.arange(n_azimuth)[:, None] - np.arange(n_azimuth)[None, :]) % n_azimuth
        self._log_K = self.log_kernel[d]
        self.shifts = np.arange(n_azimuth, dtype=np.int64)
        self.reset()

    def reset(self) -> None:
        """Forget the heading (a new track): the next frame weighs every division."""
        self.log_post: np.ndarray | None = None  # (n,) log pi_{t-1}; None: unknown
        self.mode = 0  # the division of the last update's largest posterior
        self.last_deg = np.nan  # the last update's heading, degrees
        self.log_pred: np.ndarray | None = None
        self.order = self.cols = self.shifts  # the turns of the columns; the window's columns
        self.turned: np.ndarray | None = None
        self.scores: np.ndarray | None = None  # (P, 36) the last log_weight's log c
        self.best: np.ndarray | None = None  # (P,) their best candidate's

    def _predict(self) -> np.ndarray | None:
        if self.log_post is None:
            return None
        return logsumexp(self._log_K + self.log_post[None, :], axis=1)

    def candidates(self, raw: np.ndarray) -> np.ndarray:
        """Predict the heading and turn the frame's raw feature (F,) by every division.

        Returns the (S, F) normalized candidate turns (module docstring; every division while
        the heading is unknown): the frame's observation for the filter's steps that compare
        particles (portal moves, switch tests). All 36 turns are kept for ``log_weight``.
        """
        self.log_pred = self._predict()
        n = self.n_azimuth
        if self.log_pred is None:
            self.order, self.cols = self.shifts, self.shifts
        else:
            # the turns in order from the window's first: a subject turned by whole divisions
            # gives the same (S, F) array, so the same track to the last bit
            start = self.mode - self.window
            self.order = (start + self.shifts) % n
            # the window, and every turn the belief still holds (a second, e.g. mirrored, mode)
            lp = self.log_pred[self.order]
            held = np.flatnonzero(lp >= lp.max() + np.log(HELD))
            self.cols = np.union1d(np.arange(2 * self.window + 1), held)
        turned = azimuth_shifts(raw, self.order, n_azimuth=n)
        self.turned = np.asarray(self.normalize(turned), dtype=np.float64)
        self.scores = None
        return self.turned[self.cols]

    def log_weight(self, models: list[Any], bounds: np.ndarray, x: torch.Tensor) -> np.ndarray:
        """Step 3 with a tracked heading: (P,) log c, each particle's best candidate turn.

        ``models`` are the state space's models, ``bounds`` the particles' model slices
        (``BankStateSpace.bounds``). Keeps the (P, 36) scores for ``update``. -inf (never
        NaN) for a particle at a non-finite place or with a non-finite prediction.
        """
        L = sliced_scores(models, bounds, x, lambda m, xs: m.obs.log_c_candidates(
            xs, self.turned, self.w_v, self.w_o), self.n_azimuth)
        self.scores = L
        self.best = L[:, self.cols].max(axis=1)
        return self.best

    def coast(self) -> float:
        """A frame without evidence: the heading belief is only predicted; returns the held
        heading (deg; NaN before the first update)."""
        if self.log_post is None:
            return np.nan
        self.log_post = self._predict() if self.log_pred is None else self.log_pred
        self.log_pred = None
        return self.last_deg  # held, as the pose is

    def update(self, logc: np.ndarray) -> float:
        """The heading filter's update (module docstring) from the scores of the last
        ``log_weight``; ``logc`` (P,) are the particles' weights of the frame (their best
        turn's log c plus any prior, e.g. M5's model mass). Returns the heading in degrees."""
        if self.scores is None:
            raise RuntimeError("HeadingSearch.update before log_weight on this frame")
        # each particle's prior weight (M5's model mass: log c less its best turn's Eq. 1)
        with np.errstate(invalid="ignore"):
            prior = np.asarray(logc, dtype=np.float64) - self.best
        prior[~np.isfinite(prior)] = -np.inf
        e = np.empty(self.n_azimuth)
        e[self.order] = logsumexp(self.scores + prior[:, None], axis=0)
        if not np.isfinite(e).any():
            return self.coast()
        post = e if self.log_pred is None else e + self.log_pred
        self.log_post = post - logsumexp(post)
        self.log_pred = None
        self.mode = int(np.argmax(self.log_post))
        self.last_deg = self._degrees(self.log_post)
        return self.last_deg

    def _degrees(self, log_post: np.ndarray) -> float:
        """The heading (deg) at the mode of ``log_post``, refined by the parabola through
        the log posterior of its neighbours."""
        n = self.n_azimuth
        j = int(np.argmax(log_post))
        a, b, c = log_post[(j - 1) % n], log_post[j], log_post[(j + 1) % n]
        den = a - 2.0 * b + c
        frac = (float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))
                if den < 0 and np.isfinite(den) else 0.0)
        # the observation turned by +s matches the heading-free model: the subject faces -s
        deg = -(j + frac) * 360.0 / n
        return float((deg + 180.0) % 360.0 - 180.0)

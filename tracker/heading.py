"""The subject's heading, tracked through the volume descriptor's azimuth bins (issue 12 §3).

A subject turned about the vertical axis by a whole number of azimuth divisions (10 degrees
of the paper's 36) has the cyclically shifted volume descriptor
(``descriptors.volume.azimuth_shifts``), and the poses of a bank are heading-free. So the
heading is not a dimension of the latent space: at every frame the observation is offered to
Eq. 1 turned by a few candidate headings around the last one, each particle takes its best
candidate (``ModelLikelihood.log_c`` with (S, F) candidates), and the frame's heading is the
candidate that best explains the selected model's particles.

Decisions
---------
- Candidates: the last heading +- ``heading_window`` divisions (default 2: up to 20 degrees a
  frame, 600 degrees/s at 30 fps, well above a turning person's), all 36 at the first frame and
  after a re-spread (the heading is then unknown).
- The frame's heading: the candidate s maximizing log sum_i c_i(s) over the selected model's
  particles, refined to a fraction of a division by the parabola through its neighbours'
  scores. Reported in degrees, counter-clockwise about +z, in [-180, 180), relative to the
  heading of the bank's training captures (treadmill placement faces them one way).
- Shape contexts come from one view: a turn changes the silhouette, not a shift of it, so
  the heading cannot be read off them this way; ``heading="track"`` needs a volume bank.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from scipy.special import logsumexp

from hulltrack.descriptors.volume import N_AZIMUTH, VOLUME_DIM, azimuth_shifts

__all__ = ["HeadingSearch"]


class HeadingSearch:
    """The heading state of one track and its candidate observations (module docstring).

    Parameters
    ----------
    normalize : the bank's raw -> normalized feature map (``ModelBank.normalize``).
    feature_dim : the bank's feature dimension (must be the volume descriptor's).
    window : candidate headings either side of the last, in azimuth divisions.
    """

    def __init__(self, normalize: Callable[[np.ndarray], np.ndarray], feature_dim: int,
                 window: int = 2, n_azimuth: int = N_AZIMUTH) -> None:
        if feature_dim != VOLUME_DIM:
            raise ValueError(f"a tracked heading needs volume descriptors ({VOLUME_DIM} values "
                             f"a frame); this bank's features have {feature_dim} (shape "
                             "contexts come from one view, see tracker.heading)")
        if not 0 <= window < n_azimuth // 2:
            raise ValueError(f"heading_window must be in [0, {n_azimuth // 2}), got {window}")
        self.normalize = normalize
        self.window = window
        self.n_azimuth = n_azimuth
        self.last: int | None = None  # the last frame's heading, in divisions
        self.shifts = np.zeros(1, dtype=np.int64)

    def reset(self) -> None:
        """Forget the heading (a re-spread): the next frame searches every division."""
        self.last = None

    def candidates(self, raw: np.ndarray) -> np.ndarray:
        """(S, F) the frame's raw feature turned by each candidate shift, normalized."""
        if self.last is None:
            self.shifts = np.arange(self.n_azimuth, dtype=np.int64)
        else:
            self.shifts = self.last + np.arange(-self.window, self.window + 1, dtype=np.int64)
        turned = azimuth_shifts(raw, self.shifts % self.n_azimuth, n_azimuth=self.n_azimuth)
        return np.asarray(self.normalize(turned), dtype=np.float64)

    def update(self, obs, x: torch.Tensor, f: np.ndarray, w_v: float, w_o: float) -> float:
        """The frame's heading in degrees from the selected model's particles ``x`` and its
        likelihood ``obs`` (``ModelLikelihood``) on the candidates ``f`` (S, F)."""
        L = obs.log_c_candidates(x, f, w_v, w_o)  # (P_k, S)
        score = logsumexp(L, axis=0)
        if not np.isfinite(score).any():
            return np.nan
        j = int(np.argmax(score))
        frac = 0.0
        if 0 < j < len(score) - 1 and np.all(np.isfinite(score[j - 1:j + 2])):
            a, b, c = score[j - 1], score[j], score[j + 1]
            den = a - 2.0 * b + c
            frac = float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den < 0 else 0.0
        s = int(self.shifts[j])
        self.last = s % self.n_azimuth
        # the observation turned by +s matches the heading-free model: the subject faces -s
        deg = -(s + frac) * 360.0 / self.n_azimuth
        return float((deg + 180.0) % 360.0 - 180.0)

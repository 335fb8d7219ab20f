"""What ``track`` keeps of every frame, as collectors (the *particles* package's idea).

A collector sees every ``FrameEstimate`` of a track (``collect(t, estimate)``) and gives the
``TrackResult`` fields it filled (``fields()``). ``EstimateCollector`` keeps the estimates and
flags (always), ``ParticleCollector`` the particles, their model and log likelihood (for
logging, ``keep_particles=True``); ``track`` accepts further collectors, e.g. to log frames
as they come.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from hulltrack.motion.skeleton import POSE_DIM
from hulltrack.tracker.result import FrameEstimate

__all__ = ["Collector", "EstimateCollector", "ParticleCollector"]


class Collector(Protocol):
    def collect(self, t: int, e: FrameEstimate) -> None: ...
    def fields(self) -> dict[str, Any]: ...


class EstimateCollector:
    """The per-frame estimates of T frames of a bank of M models in d latent dimensions."""

    def __init__(self, T: int, M: int, d: int) -> None:
        self.poses = np.zeros((T, POSE_DIM))
        self.latent_mean = np.zeros((T, d))
        self.selected = np.zeros(T, dtype=np.int64)
        self.selected_action: list[str] = []
        self.counts = np.zeros((T, M), dtype=np.int64)
        self.log_scores = np.zeros((T, M))
        self.score_share = np.zeros((T, M))
        self.flags = np.zeros((3, T), dtype=bool)  # respread, observed, switched
        self.heading = np.full(T, np.nan)

    def collect(self, t: int, e: FrameEstimate) -> None:
        self.poses[t], self.latent_mean[t], self.selected[t] = e.pose, e.latent_mean, e.selected
        self.selected_action.append(e.selected_action)
        self.counts[t], self.log_scores[t], self.score_share[t] = (e.counts, e.log_scores,
                                                                   e.score_share)
        self.flags[:, t] = e.respread, e.observed, e.switched
        self.heading[t] = e.heading

    def fields(self) -> dict[str, Any]:
        return {"poses": self.poses, "latent_mean": self.latent_mean, "selected": self.selected,
                "selected_action": self.selected_action, "counts": self.counts,
                "log_scores": self.log_scores, "score_share": self.score_share,
                "respread": self.flags[0], "observed": self.flags[1], "switched": self.flags[2],
                "heading": None if np.isnan(self.heading).all() else self.heading}


class ParticleCollector:
    """Every frame's P particles: (T, P, d) float32 places, (T, P) int16 models and (T, P)
    float32 log c (compact for logging)."""

    def __init__(self, T: int, P: int, d: int) -> None:
        self.particles = np.zeros((T, P, d), np.float32)
        self.particle_model = np.zeros((T, P), np.int16)
        self.particle_logc = np.zeros((T, P), np.float32)

    def collect(self, t: int, e: FrameEstimate) -> None:
        self.particles[t], self.particle_model[t], self.particle_logc[t] = (
            e.particles, e.particle_model, e.particle_logc)

    def fields(self) -> dict[str, Any]:
        return {"particles": self.particles, "particle_model": self.particle_model,
                "particle_logc": self.particle_logc}

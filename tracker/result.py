"""What the filter says: ``FrameEstimate`` (one frame) and ``TrackResult`` (a whole track).

``TrackResult`` keeps only ``to_dict`` / ``from_dict`` (arrays and metadata); its file format
is in ``tools/io/track_file.py``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hulltrack.motion.skeleton import Skeleton, forward_kinematics

__all__ = ["FrameEstimate", "TrackResult"]


@dataclass
class FrameEstimate:
    """What the filter says about one frame (``MultiModelFilter.step``)."""

    pose: np.ndarray  # (51,)
    latent_mean: np.ndarray  # (d,) weighted mean latent in the selected model
    selected: int
    selected_action: str
    counts: np.ndarray  # (M,) particles per model
    log_scores: np.ndarray  # (M,) log sum of likelihoods per model (-inf: none)
    score_share: np.ndarray  # (M,) each model's share of the total likelihood
    respread: bool
    observed: bool
    switched: bool  # the selected model changed at this frame
    particles: np.ndarray  # (P, d)
    particle_model: np.ndarray  # (P,)
    particle_logc: np.ndarray  # (P,) log c of Eq. 1 (0 on frames without evidence)
    heading: float = float("nan")  # degrees (``tracker.heading``); NaN: not tracked


_PARTICLE_FIELDS = ("particles", "particle_model", "particle_logc")


@dataclass
class TrackResult:
    """A whole track.

    Attributes
    ----------
    method : "M1" .. "M5"
    seed : int
    model_names : (M,) names of the bank's models ("unified" for M1 / M2)
    actions : the bank's actions
    poses : (T, 51) estimated heading-free, root-relative poses
    latent_mean : (T, d) weighted mean latent of the selected model
    selected : (T,) int index of the selected model
    selected_action : (T,) str
    counts : (T, M) int particles per model
    log_scores : (T, M) log of each model's score (sum of likelihoods); -inf = no particle;
        the log particle count on frames without evidence
    score_share : (T, M) each model's share of the frame's likelihood mass (counts / P on
        frames without observation)
    respread : (T,) bool, the particles were re-spread at this frame
    observed : (T,) bool, the frame had a usable feature
    switched : (T,) bool, the selected model changed at this frame
    config : dict (TrackerConfig.to_dict())
    particles : (T, P, d) float32 or None
    particle_model : (T, P) int16 or None
    particle_logc : (T, P) float32 or None
    heading : (T,) float degrees about +z relative to the training captures' heading
        (``TrackerConfig.heading="track"``), or None when the heading was not tracked
    """

    method: str
    seed: int
    model_names: list[str]
    actions: list[str]
    poses: np.ndarray
    latent_mean: np.ndarray
    selected: np.ndarray
    selected_action: list[str]
    counts: np.ndarray
    log_scores: np.ndarray
    score_share: np.ndarray
    respread: np.ndarray
    observed: np.ndarray
    switched: np.ndarray
    config: dict = field(default_factory=dict)
    particles: np.ndarray | None = None
    particle_model: np.ndarray | None = None
    particle_logc: np.ndarray | None = None
    heading: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return len(self.poses)

    @property
    def has_particles(self) -> bool:
        """The per-frame particles were kept (``track(..., keep_particles=True)``)."""
        return self.particles is not None

    def positions(self, skeleton: Skeleton) -> np.ndarray:
        """(T, 17, 3) root-relative joint positions of the estimate on ``skeleton`` (metres)."""
        return forward_kinematics(skeleton, self.poses)

    def to_dict(self) -> dict[str, Any]:
        """Every field by name: arrays as they are (not copied), the particle arrays None
        when not kept; ``from_dict`` reads it back."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrackResult:
        """A track from ``to_dict``'s dict (or one read from a file).

        Raises
        ------
        KeyError
            A required entry is missing (its name in the message).
        ValueError
            The particle arrays are present in part, or an unknown entry.
        """
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown track entries {sorted(unknown)}")
        kept = [d.get(k) is not None for k in _PARTICLE_FIELDS]
        if any(kept) and not all(kept):
            raise ValueError(f"the particle entries {_PARTICLE_FIELDS} go together")
        required = [f.name for f in dataclasses.fields(cls)
                    if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
        missing = [k for k in required if k not in d]
        if missing:
            raise KeyError(f"track entries {missing} missing")
        return cls(
            method=str(d["method"]), seed=int(d["seed"]),
            model_names=[str(s) for s in d["model_names"]],
            actions=[str(s) for s in d["actions"]],
            poses=d["poses"], latent_mean=d["latent_mean"], selected=d["selected"],
            selected_action=[str(s) for s in d["selected_action"]], counts=d["counts"],
            log_scores=d["log_scores"], score_share=d["score_share"],
            respread=d["respread"], observed=d["observed"], switched=d["switched"],
            config=dict(d.get("config") or {}),
            **{k: d.get(k) for k in _PARTICLE_FIELDS},
            heading=None if d.get("heading") is None else np.asarray(d["heading"], dtype=float),
        )

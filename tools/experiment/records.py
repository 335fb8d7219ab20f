"""What a run produces, one record per test sequence and estimate; reports are built from them.

``SequenceInfo``: how a test sequence was built (its clips, offsets, transition windows and
capture). ``Record``: one estimate of one test sequence's poses, either a method's track
(M1-M5, with a feature type) or a reference of the error budget (``NEAREST_POSE``, which
needs no features). An error budget adds references as more records with their own
``method`` names; a protocol other than the paper's sets ``protocol``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["NEAREST_POSE", "Record", "SequenceInfo"]

NEAREST_POSE = "nearest_pose"
"""The ``method`` of the nearest-training-pose reference (``floors.nearest_pose_mm``)."""


@dataclass(frozen=True)
class SequenceInfo:
    """A test sequence as run: what it was built from (``results["sets"][n]["sequences"]``)."""

    set: int
    name: str
    t: str
    kind: str
    frames: int
    note: str
    clips: tuple[str, ...]  # each clip described, with its phase offset
    transitions: tuple[tuple[int, int], ...]
    transition_frames: int
    capture: str
    labels: tuple[str, ...] = field(default=(), repr=False)

    def to_dict(self) -> dict:
        return {"t": self.t, "kind": self.kind, "frames": self.frames, "note": self.note,
                "clips": list(self.clips), "transitions": [list(w) for w in self.transitions],
                "transition_frames": self.transition_frames, "capture": self.capture}


@dataclass(frozen=True)
class Record:
    """One estimate of one test sequence: its per-frame RMS joint errors and selection.

    feature : the feature type of the method's bank; None for a reference without features
    rms_mm, frames : as the evaluation reports them (``tools.pipeline.evaluate``)
    selection_accuracy(_away) : fraction of frames whose selected model is the true action
        (all frames / away from transitions); None where it does not apply
    """

    set: int
    sequence: str
    t: str
    method: str
    feature: str | None
    per_frame_mm: np.ndarray = field(repr=False)
    rms_mm: float
    frames: int
    selection_accuracy: float | None = None
    selection_accuracy_away: float | None = None
    per_action_rms_mm: dict[str, float] | None = None
    track: str | None = None
    protocol: str = "paper"

    @classmethod
    def reference(cls, set_: int, sequence: str, t: str, method: str,
                  per_frame_mm: np.ndarray, protocol: str = "paper") -> Record:
        """A reference's record from its per-frame errors."""
        per_frame_mm = np.asarray(per_frame_mm, dtype=float)
        return cls(set_, sequence, t, method, None, per_frame_mm,
                   float(np.sqrt(np.mean(np.square(per_frame_mm)))), len(per_frame_mm),
                   protocol=protocol)

    @classmethod
    def from_evaluation(cls, set_: int, sequence: str, t: str, method: str, feature: str,
                        report: dict, protocol: str = "paper") -> Record:
        """A method's record from ``tools.pipeline.evaluate``'s report of its track."""
        return cls(set_, sequence, t, method, feature,
                   np.asarray(report["per_frame_mm"], dtype=float), report["rms_mm"],
                   report["frames"], report.get("selection_accuracy"),
                   report.get("selection_accuracy_away"), report.get("per_action_rms_mm"),
                   report.get("track"), protocol)

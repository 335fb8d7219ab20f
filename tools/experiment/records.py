"""What a run produces, one record per test sequence and estimate; reports are built from them.

``SequenceInfo``: how a test sequence was built (its clips, offsets, transition windows and
capture). ``Record``: one estimate of one test sequence's poses: a method's track (M1-M5,
with a feature type) or one of the error budget's figures (issue 11 section 1):
``NEAREST_POSE`` (the representation floor, no features), ``MODEL_FLOOR`` (the independent
bank's model floor), ``FEATURE_OPTIMUM`` (per frame, the latent point Eq. 1 scores highest,
without dynamics) and ``ORACLE`` (the M5 filter with its particles held in the true
action's model). Frames whose action has no model in the record's banks are NaN in
``per_frame_mm`` and counted in ``no_model``; ``protocol`` and ``group`` say which training
the record's banks had.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from hulltrack.tracker.metrics import transition_mask

__all__ = [
    "BUDGET",
    "FEATURE_OPTIMUM",
    "FIGURE_NAMES",
    "MODEL_FLOOR",
    "NAMING",
    "NEAREST_POSE",
    "ORACLE",
    "SELECTION_MARGIN",
    "Record",
    "SequenceInfo",
    "finite_rms",
    "selection_accuracy",
]

NEAREST_POSE = "nearest_pose"
"""The ``method`` of the nearest-training-pose reference (``floors.nearest_pose_mm``)."""
MODEL_FLOOR = "model_floor"
"""The ``method`` of the model floor (``floors.model_floor_mm``)."""
FEATURE_OPTIMUM = "feature_optimum"
"""The ``method`` of the feature optimum (``floors.feature_optimum_mm``)."""
ORACLE = "oracle"
"""The ``method`` of the oracle-selection track (``tools.pipeline.track(oracle=True)``)."""
BUDGET = (NEAREST_POSE, MODEL_FLOOR, FEATURE_OPTIMUM, ORACLE)
"""The error budget's figures beside the methods, in the budget table's order."""
NAMING = (NEAREST_POSE, MODEL_FLOOR, FEATURE_OPTIMUM)
"""The budget figures that name an action per frame (the budget's selection half)."""
FIGURE_NAMES = {NEAREST_POSE: "nearest training pose", MODEL_FLOOR: "model floor",
                FEATURE_OPTIMUM: "feature optimum", ORACLE: "oracle selection"}
"""How the tables and notes call the budget's figures."""

SELECTION_MARGIN = 15
"""Frames either side of a change of label left out of "away from transitions" (as
``tools.pipeline.evaluate``)."""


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
        actions = dict.fromkeys(self.labels)
        return {"t": self.t, "kind": self.kind, "frames": self.frames, "note": self.note,
                "clips": list(self.clips), "transitions": [list(w) for w in self.transitions],
                "transition_frames": self.transition_frames, "capture": self.capture,
                "frames_per_action": {a: self.labels.count(a) for a in actions}}


def selection_accuracy(selected: Sequence[str], labels: Sequence[str], scored: np.ndarray,
                       margin: int = 0) -> float | None:
    """Fraction of the ``scored`` frames whose selected action is the true one; ``margin``:
    frames within it of a change of the true label (``tracker.metrics.transition_mask``, on
    every frame's label) are left out too. None when no frame is left."""
    sel, lab = np.asarray(list(selected)), np.asarray(list(labels))
    keep = np.asarray(scored, dtype=bool) & ~transition_mask(lab, margin)
    return float(np.mean(sel[keep] == lab[keep])) if keep.any() else None


def finite_rms(*per_frame_mm: np.ndarray) -> float:
    """The RMS over the finite values (the frames with a model) of one or more per-frame
    error arrays (mm); NaN when there is none."""
    ok = np.concatenate([np.asarray(e, dtype=float).ravel() for e in per_frame_mm] or [[]])
    ok = ok[np.isfinite(ok)]
    return float(np.sqrt(np.mean(np.square(ok)))) if len(ok) else float("nan")


@dataclass(frozen=True)
class Record:
    """One estimate of one test sequence: its per-frame RMS joint errors and selection.

    feature : the feature type of the estimate's bank; None for a reference without features
    per_frame_mm : (T,) mm, NaN on the ``no_model`` frames
    rms_mm, frames : over the frames with a model
    selection_accuracy(_away) : fraction of those frames whose selected model is the true
        action (all frames / away from transitions); for a budget figure, the action it names
        (``reference``'s ``named``); None where it does not apply
    no_model : frames left out because their action has no model in the record's banks
    seed_per_frame_mm : a track of several seeds (``pooled``): each seed's per-frame errors;
        empty for one seed or a budget figure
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
    group: str = ""
    no_model: int = 0
    seed_per_frame_mm: tuple[np.ndarray, ...] = field(default=(), repr=False)

    @classmethod
    def reference(cls, set_: int, sequence: str, t: str, method: str,
                  per_frame_mm: np.ndarray, protocol: str = "paper", feature: str | None = None,
                  group: str = "", named: Sequence[str] | None = None,
                  labels: Sequence[str] | None = None) -> Record:
        """A budget figure's record from its per-frame errors (NaN: a frame without model).

        ``named``, with the true ``labels``: the action the figure names on each frame (the
        nearest training pose's, the model floor's, the feature optimum's); its selection
        accuracy is then counted over the frames with a figure, as a track's.
        """
        per_frame_mm = np.asarray(per_frame_mm, dtype=float)
        finite = np.isfinite(per_frame_mm)
        ok = int(finite.sum())
        sel = (None, None)
        if named is not None and labels is not None:
            if not len(named) == len(labels) == len(per_frame_mm):
                raise ValueError(f"{sequence}: {len(named)} named actions and {len(labels)} "
                                 f"labels for {len(per_frame_mm)} frames")
            sel = (selection_accuracy(named, labels, finite),
                   selection_accuracy(named, labels, finite, SELECTION_MARGIN))
        return cls(set_, sequence, t, method, feature, per_frame_mm, finite_rms(per_frame_mm), ok,
                   *sel, protocol=protocol, group=group, no_model=len(per_frame_mm) - ok)

    @classmethod
    def pooled(cls, records: Sequence[Record]) -> Record:
        """One record of the tracks of one sequence and method with several seeds: per frame
        the root mean square over the seeds (so that the RMS over frames is the RMS over
        every seed's frames), the selection accuracies averaged over the seeds, and each
        seed's per-frame errors kept (``seed_per_frame_mm``). One record is returned as it is.
        """
        records = list(records)
        if len(records) == 1:
            return records[0]
        first = records[0]
        if len({(r.set, r.sequence, r.method, r.feature, r.protocol, r.group, len(r.per_frame_mm))
                for r in records}) != 1:
            raise ValueError(f"{first.sequence}: only tracks of one sequence, method and bank "
                             "pool over seeds")
        seeds = tuple(np.asarray(r.per_frame_mm, dtype=float) for r in records)
        per_frame = np.sqrt(np.mean(np.square(np.stack(seeds)), axis=0))
        acc = {}
        for key in ("selection_accuracy", "selection_accuracy_away"):
            vals = [getattr(r, key) for r in records]
            acc[key] = None if any(v is None for v in vals) else float(np.mean(vals))
        per_action = None
        if all(r.per_action_rms_mm for r in records):
            actions = [a for a in first.per_action_rms_mm
                       if all(a in r.per_action_rms_mm for r in records)]
            per_action = {a: float(np.sqrt(np.mean([r.per_action_rms_mm[a] ** 2
                                                    for r in records]))) for a in actions}
        return cls(first.set, first.sequence, first.t, first.method, first.feature, per_frame,
                   finite_rms(per_frame), first.frames, acc["selection_accuracy"],
                   acc["selection_accuracy_away"], per_action, first.track, first.protocol,
                   first.group, first.no_model, seeds)

    @classmethod
    def from_evaluation(cls, set_: int, sequence: str, t: str, method: str, feature: str,
                        report: dict, protocol: str = "paper", group: str = "",
                        scored: np.ndarray | None = None,
                        selected: Sequence[str] | None = None,
                        labels: Sequence[str] | None = None) -> Record:
        """A track's record from ``tools.pipeline.evaluate``'s report of it.

        ``scored``: the frames with a model (None: all); where some have none, the errors of
        the others make the RMS, and the selection is counted over them from ``selected``
        (the track's) against ``labels`` (evaluate gives none when a label has no model).
        """
        per_frame = np.asarray(report["per_frame_mm"], dtype=float)
        if scored is None or np.all(scored):
            return cls(set_, sequence, t, method, feature, per_frame, report["rms_mm"],
                       report["frames"], report.get("selection_accuracy"),
                       report.get("selection_accuracy_away"), report.get("per_action_rms_mm"),
                       report.get("track"), protocol, group)
        scored = np.asarray(scored, dtype=bool)
        if selected is None or labels is None:
            raise ValueError(f"{sequence}: a record with frames without model needs the "
                             "track's selected actions and the labels")
        per_frame = np.where(scored, per_frame, np.nan)
        return cls(set_, sequence, t, method, feature, per_frame, finite_rms(per_frame),
                   int(scored.sum()), selection_accuracy(selected, labels, scored),
                   selection_accuracy(selected, labels, scored, SELECTION_MARGIN),
                   report.get("per_action_rms_mm"), report.get("track"), protocol, group,
                   int((~scored).sum()))

"""Protocols: which training clips serve each test sequence (the banks it is tracked with).

A protocol maps (set, test sequence) to a ``Training``, or to None when the sequence is not
part of it; the runner trains one group of banks per distinct ``Training`` and tracks every
sequence with its group's banks.

- ``paper``: the paper's protocol: every sequence of a set gets the set's own training clips
  (one group per set).
- ``loso``: leave one subject out (issue 11 section 3): a sequence of CMU subject S gets, per
  action, the clips of every subject but S (the set's own and ``[loso.train]``'s), so one
  group per test subject; an action that only S performs has no clip, hence no model.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from hulltrack.tools.experiment.sets import Clip, ExperimentSet, Loso, Sequence

__all__ = ["PROTOCOLS", "Protocol", "Training", "group_by_training", "loso", "make_protocol",
           "paper"]

PROTOCOLS = ("paper", "loso")
"""The protocols a run can use (``--protocol``; "both" runs them all)."""


@dataclass(frozen=True)
class Training:
    """The training clips of one group of banks, per action in training order.

    name : the group's folder under ``banks/set<n>/`` ("": the folder itself)
    left_out : the CMU subject none of the clips comes from (LOSO), else None
    missing : the set's actions without a clip here: they have no model in these banks
    """

    name: str
    actions: tuple[tuple[str, tuple[Clip, ...]], ...]
    left_out: int | None = None
    missing: tuple[str, ...] = ()

    @property
    def clips(self) -> dict[str, tuple[Clip, ...]]:
        return dict(self.actions)


Protocol = Callable[[ExperimentSet, Sequence], "Training | None"]


def paper(s: ExperimentSet, seq: Sequence) -> Training:
    """The paper's protocol: the set's training clips for every test sequence."""
    return Training("", tuple(s.train.items()))


def loso(data: Loso) -> Protocol:
    """The leave-one-subject-out protocol of ``data`` (``sets.toml``'s ``[loso]``).

    A sequence is part of it when its set is one of ``data.sets`` and all its clips come from
    one CMU subject S of ``data.subjects``; each action is then trained on
    ``data.pool(set)``'s clips of other subjects (in the pool's order), and an action left
    with none is ``missing``.
    """

    def protocol(s: ExperimentSet, seq: Sequence) -> Training | None:
        subjects = seq.cmu_subjects
        if (s.number not in data.sets or len(subjects) != 1
                or not subjects <= set(data.subjects)):
            return None
        (left_out,) = subjects
        kept = [(a, tuple(c for c in clips if c.cmu_subject != left_out))
                for a, clips in data.pool(s).items()]
        return Training(f"loso_s{left_out:02d}", tuple((a, cs) for a, cs in kept if cs),
                        left_out, tuple(a for a, cs in kept if not cs))

    return protocol


def make_protocol(name: str, data: Loso | None) -> Protocol:
    """The protocol called ``name`` (one of ``PROTOCOLS``); ``data``: the LOSO data."""
    if name == "paper":
        return paper
    if name == "loso":
        if data is None:
            raise ValueError("the loso protocol needs a [loso] table in sets.toml")
        return loso(data)
    raise ValueError(f"unknown protocol {name!r} (known: {', '.join(PROTOCOLS)}, both)")


def group_by_training(s: ExperimentSet, protocol: Protocol) -> dict[Training, list[Sequence]]:
    """The set's test sequences grouped by their training, in the order first met (the
    sequences the protocol leaves out are in no group)."""
    groups: dict[Training, list[Sequence]] = {}
    for q in s.sequences:
        training = protocol(s, q)
        if training is not None:
            groups.setdefault(training, []).append(q)
    return groups

"""Protocols: which training clips serve each test sequence (the banks it is tracked with).

A protocol maps (set, test sequence) to a ``Training``; the runner trains one group of banks
per distinct ``Training`` and tracks every sequence with its group's banks. The paper's
protocol gives every sequence of a set the set's own training clips (one group per set). A
leave-one-subject-out protocol would give each sequence the clips of every training subject
but its own, and so one group per test subject.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from hulltrack.tools.experiment.sets import Clip, ExperimentSet, Sequence

__all__ = ["PROTOCOLS", "Protocol", "Training", "group_by_training", "paper"]


@dataclass(frozen=True)
class Training:
    """The training clips of one group of banks, per action in training order.

    name : the group's folder under ``banks/set<n>/`` ("": the folder itself)
    """

    name: str
    actions: tuple[tuple[str, tuple[Clip, ...]], ...]

    @property
    def clips(self) -> dict[str, tuple[Clip, ...]]:
        return dict(self.actions)


Protocol = Callable[[ExperimentSet, Sequence], Training]


def paper(s: ExperimentSet, seq: Sequence) -> Training:
    """The paper's protocol: the set's training clips for every test sequence."""
    return Training("", tuple(s.train.items()))


PROTOCOLS: dict[str, Protocol] = {"paper": paper}


def group_by_training(s: ExperimentSet, protocol: Protocol) -> dict[Training, list[Sequence]]:
    """The set's test sequences grouped by their training, in the order first met."""
    groups: dict[Training, list[Sequence]] = {}
    for q in s.sequences:
        groups.setdefault(protocol(s, q), []).append(q)
    return groups

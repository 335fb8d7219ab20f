"""Observers of a stage: what watches the per-frame results go by without touching them.

A stage yields its results frame by frame; the edge that runs it (``cache.run``, the pipeline)
passes the stream through ``observe``, which hands each result to every observer and yields it
on unchanged. Progress bars (tools/progress.py) and rerun recordings (tools/recordings.py) are
observers; so a recording, a progress bar or neither computes the same numbers.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from typing import Any, TypeVar

__all__ = ["Observer", "observe"]

T = TypeVar("T")


class Observer:
    """Base class: ``start``, then ``frame`` per result, then ``finish`` (or ``abort``).

    ``replays``: whether the observer wants the frames of a cached result too (a recording
    does; a progress bar of work not done does not).
    """

    replays: bool = False

    def start(self, total: int | None) -> None:
        """Before the first frame; ``total`` is the number of frames when known."""

    def frame(self, item: Any) -> None:
        """One per-frame result; must not modify it."""

    def finish(self) -> None:
        """After the last frame, when the stage completed."""

    def abort(self, exc: BaseException) -> None:
        """When the stage failed or was stopped; ``finish`` is not called."""


def observe(items: Iterable[T], observers: Sequence[Observer],
            total: int | None = None) -> Iterator[T]:
    """Yield ``items`` unchanged, showing each to every observer first.

    The observers are started with the first item requested and finished after the last;
    when the stream fails (or its consumer stops early) they are aborted instead.
    """
    started: list[Observer] = []
    try:
        for o in observers:
            o.start(total)
            started.append(o)
        for item in items:
            for o in observers:
                o.frame(item)
            yield item
    except BaseException as exc:
        for o in reversed(started):
            o.abort(exc)
        raise
    for o in reversed(started):
        o.finish()

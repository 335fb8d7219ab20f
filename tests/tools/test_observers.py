"""Observers see every per-frame result and change none; they are finished or aborted once."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hulltrack.tools.observers import Observer, observe


class Log(Observer):
    def __init__(self) -> None:
        self.events: list = []

    def start(self, total):
        self.events.append(("start", total))

    def frame(self, item):
        self.events.append(("frame", item))

    def finish(self):
        self.events.append(("finish",))

    def abort(self, exc):
        self.events.append(("abort", type(exc).__name__))


@given(st.lists(st.integers()))
def test_items_pass_unchanged_and_every_observer_sees_them_in_order(items):
    a, b = Log(), Log()
    out = list(observe(iter(items), [a, b], total=len(items)))
    assert out == items
    expected = [("start", len(items)), *[("frame", x) for x in items], ("finish",)]
    assert a.events == expected and b.events == expected


def test_a_failing_stream_aborts_the_observers_and_raises():
    def stream():
        yield 1
        raise RuntimeError("frame 2 unreadable")

    log = Log()
    with pytest.raises(RuntimeError, match="frame 2"):
        list(observe(stream(), [log]))
    assert log.events == [("start", None), ("frame", 1), ("abort", "RuntimeError")]


def test_a_consumer_that_stops_early_aborts_the_observers():
    log = Log()
    gen = observe(iter(range(5)), [log])
    assert next(gen) == 0
    gen.close()
    assert log.events[-1] == ("abort", "GeneratorExit")
    assert ("finish",) not in log.events

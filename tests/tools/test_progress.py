"""Progress bars (issue 14): a tqdm bar on a terminal only; in a log at most one line per
10 s, and a closing line for a bar that wrote any; nothing when switched off (-q)."""

from __future__ import annotations

import io
import logging

import pytest
from tqdm import tqdm

from hulltrack.tools import progress
from hulltrack.tools.progress import INTERVAL_S, LogBar, ProgressBar, bar, iterate


class _Lines(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())


@pytest.fixture
def lines():
    logger = logging.getLogger("hulltrack.tools.progress")
    handler, level = _Lines(), logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    yield handler.lines
    logger.removeHandler(handler)
    logger.setLevel(level)
    progress.set_enabled(True)


class _Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_a_log_bar_writes_at_most_one_line_per_interval(lines):
    clock = _Clock()
    b = LogBar("track M5", total=1600, clock=clock)
    for _ in range(1600):  # 1600 frames at 1/16 s (exact in binary): 100 s
        clock.t += 0.0625
        b.update()
    b.close()
    b.close()  # closing twice writes nothing more
    # one line per 10 s while running (the last at 100 s shows 2000/2000), no extra close line
    assert len(lines) == int(100 / INTERVAL_S)
    assert lines[0] == "track M5: 160/1600 frame (10%), 16.0 frame/s, 10 s"
    assert lines[-1] == "track M5: 1600/1600 frame (100%), 16.0 frame/s, 100 s"


def test_a_short_bar_writes_nothing_and_a_long_one_closes_with_its_count(lines):
    clock = _Clock()
    b = LogBar("reconstruct", total=50, clock=clock)
    for _ in range(50):
        clock.t += 0.1  # 5 s in all: under the interval
        b.update()
    b.close()
    assert lines == []
    b = LogBar("train walk", total=100, unit="iter", clock=clock)
    clock.t += 12
    b.n = 30
    b.set_postfix(objective="1.5")
    b.refresh()
    clock.t += 1
    b.n = 40
    b.close()
    assert lines == ["train walk: 30/100 iter (30%), 2.5 iter/s, 12 s, objective=1.5",
                     "train walk: 40/100 iter (40%), 3.1 iter/s, 13 s, objective=1.5"]


def test_bars_only_on_a_terminal_and_none_when_off(monkeypatch, lines):
    class _Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr("sys.stderr", _Tty())
    tty_bar = bar("x", 3)
    assert isinstance(tty_bar, tqdm)
    tty_bar.close()
    monkeypatch.setattr("sys.stderr", io.StringIO())
    assert isinstance(bar("x", 3), LogBar)
    progress.set_enabled(False)
    for b in (bar("x", 3), bar("y", 3, enabled=True)):
        assert not isinstance(b, (tqdm, LogBar))
    assert progress.training_bars(True) is None
    # every kind of bar takes the same calls
    obs = ProgressBar("describe")
    obs.start(3)
    obs.frame(None)
    obs.tick(2, 3)
    obs.finish()
    assert list(iterate(range(4), "synth")) == [0, 1, 2, 3]
    assert lines == []

"""Progress bars: a tqdm bar on a terminal, a log line at most every 10 s elsewhere.

Every bar of tools/ is made here (``bar``, ``iterate``, ``ProgressBar``, ``training_bars``):

- stderr is a terminal: a tqdm bar;
- stderr is not a terminal (a log file, a pipe, a batch job): no bar, but an INFO record of
  the ``hulltrack.tools.progress`` logger at most every ``INTERVAL_S`` seconds per bar
  ("track M5: 120/180 frame (67%), 4.1 frame/s, 29 s"), and a closing record with the final
  count for a bar that wrote any;
- off (``set_enabled(False)``, which ``-q`` calls, or ``enabled=False`` for one bar): nothing.

``ProgressBar`` observes a stage's frames; ``training_bars`` is the bank's progress hook (one
bar of L-BFGS iterations per model trained).
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

from tqdm import tqdm

from hulltrack.tools.observers import Observer

__all__ = ["INTERVAL_S", "LogBar", "ProgressBar", "bar", "enabled", "iterate", "set_enabled",
           "training_bars"]

INTERVAL_S = 10.0
log = logging.getLogger(__name__)
T = TypeVar("T")
_state = {"enabled": True}


def set_enabled(on: bool) -> None:
    """Switch every bar on or off (``-q`` switches them off)."""
    _state["enabled"] = bool(on)


def enabled() -> bool:
    """Whether bars are on (``set_enabled``)."""
    return _state["enabled"]


class LogBar:
    """The bar of a non-terminal: tqdm's ``update`` / ``n`` / ``total`` / ``set_postfix`` /
    ``refresh`` / ``close``, written as a log record at most every ``interval`` seconds."""

    def __init__(self, desc: str, total: int | None = None, unit: str = "frame",
                 interval: float = INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.desc, self.total, self.unit, self.n = desc, total, unit, 0
        self.interval, self._clock = interval, clock
        self._t0 = self._last = clock()
        self._postfix = ""
        self._written_n: int | None = None
        self._closed = False

    def update(self, n: int = 1) -> None:
        self.n += n
        self.refresh()

    def set_postfix(self, **values: Any) -> None:
        self._postfix = ", ".join(f"{k}={v}" for k, v in values.items())

    def refresh(self) -> None:
        now = self._clock()
        if now - self._last >= self.interval:
            self._write(now)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._written_n is not None and self._written_n != self.n:
            self._write(self._clock())

    def _write(self, now: float) -> None:
        elapsed = now - self._t0
        done = f"{self.n}/{self.total}" if self.total else f"{self.n}"
        pct = f" ({100 * self.n / self.total:.0f}%)" if self.total else ""
        rate = f", {self.n / elapsed:.1f} {self.unit}/s" if elapsed > 0 else ""
        extra = f", {self._postfix}" if self._postfix else ""
        log.info("%s: %s %s%s%s, %.0f s%s", self.desc, done, self.unit, pct, rate, elapsed,
                 extra)
        self._last, self._written_n = now, self.n


class _NoBar:
    """A bar that shows nothing (off)."""

    n, total = 0, None

    def update(self, n: int = 1) -> None:
        pass

    def set_postfix(self, **values: Any) -> None:
        pass

    def refresh(self) -> None:
        pass

    def close(self) -> None:
        pass


def bar(desc: str, total: int | None = None, unit: str = "frame", enabled: bool = True,
        leave: bool = True) -> tqdm | LogBar | _NoBar:
    """A bar (module docstring): tqdm on a terminal, a ``LogBar`` elsewhere, nothing when
    off; all three take ``update()`` and ``close()``."""
    if not (enabled and _state["enabled"]):
        return _NoBar()
    if sys.stderr.isatty():
        return tqdm(total=total, desc=desc, unit=unit, leave=leave, file=sys.stderr)
    return LogBar(desc, total, unit)


def iterate(items: Iterable[T], desc: str, total: int | None = None, unit: str = "frame",
            enabled: bool = True) -> Iterator[T]:
    """Yield ``items`` with a bar advancing by one per item."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    b = bar(desc, total, unit, enabled)
    try:
        for item in items:
            yield item
            b.update()
    finally:
        b.close()


class ProgressBar(Observer):
    """One bar over a stage's frames."""

    def __init__(self, desc: str, unit: str = "frame", enabled: bool = True) -> None:
        self.desc, self.unit, self.enabled = desc, unit, enabled
        self._bar: Any = None

    def start(self, total: int | None) -> None:
        self._bar = bar(self.desc, total, self.unit, self.enabled)

    def frame(self, item: Any) -> None:
        self._bar.update()

    def tick(self, done: int, total: int) -> None:
        """The ``progress(done, total)`` callback form (the tracker's)."""
        if self._bar is None:
            self.start(total)
        self._bar.n = done
        self._bar.refresh()

    def finish(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def abort(self, exc: BaseException) -> None:
        self.finish()


def training_bars(enabled: bool) -> Callable[[str], Callable[[int, int, float], None]] | None:
    """The bank's ``progress`` factory: label -> ``callback(iteration, max_iter, objective)``
    driving one bar per model; None when disabled."""
    if not (enabled and _state["enabled"]):
        return None

    def factory(label: str) -> Callable[[int, int, float], None]:
        b = bar(f"train {label}", unit="iter")

        def callback(iteration: int, max_iter: int, objective: float) -> None:
            b.total = max_iter
            b.n = iteration
            b.set_postfix(objective=f"{objective:.4g}")
            b.refresh()
            if iteration >= max_iter:
                b.close()

        return callback

    return factory

"""Progress bars (tqdm): shown on a terminal, off when stderr is not a tty or when asked.

``ProgressBar`` observes a stage's frames; ``training_bars`` is the bank's progress hook (one
bar of L-BFGS iterations per model trained).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from tqdm import tqdm

from hulltrack.tools.observers import Observer

__all__ = ["ProgressBar", "bar", "training_bars"]


def bar(desc: str, total: int | None = None, unit: str = "frame", enabled: bool = True,
        leave: bool = True) -> tqdm:
    """A tqdm bar; ``disable=None`` is tqdm's own "off when not a tty"."""
    return tqdm(total=total, desc=desc, unit=unit, leave=leave, disable=None if enabled else True)


class ProgressBar(Observer):
    """One bar over a stage's frames."""

    def __init__(self, desc: str, unit: str = "frame", enabled: bool = True) -> None:
        self.desc, self.unit, self.enabled = desc, unit, enabled
        self._bar: tqdm | None = None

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
    if not enabled:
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

"""The experiment's independent steps run side by side: ``Workers`` maps a job over its calls
in ``jobs`` worker processes (1: in this process, one after the other).

Each step the runner hands over (rendering and describing a capture, training a bank,
tracking a sequence, a model floor) reads its inputs from files and writes its own outputs,
and is seeded by its own name, so its result does not depend on the order, the process or
the number of workers. Workers are spawned (not forked): torch and Open3D start cleanly.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Self

__all__ = ["Workers"]


class Workers:
    """A pool of ``jobs`` worker processes for the length of a ``with`` block.

    ``map(fn, calls)``: ``fn(*call)`` for every call, the results in the calls' order; the
    first exception of a call is raised (the other calls still finish first).
    """

    def __init__(self, jobs: int) -> None:
        if int(jobs) < 1:
            raise ValueError(f"the experiment needs at least one job, got {jobs}")
        self.jobs = int(jobs)
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> Self:
        if self.jobs > 1:
            self._pool = ProcessPoolExecutor(self.jobs,
                                             mp_context=multiprocessing.get_context("spawn"))
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

    def map(self, fn: Callable[..., Any], calls: Sequence[tuple]) -> list[Any]:
        if self._pool is None:
            return [fn(*call) for call in calls]
        futures = [self._pool.submit(fn, *call) for call in calls]
        errors = [f.exception() for f in futures]
        first = next((e for e in errors if e is not None), None)
        if first is not None:
            raise first
        return [f.result() for f in futures]

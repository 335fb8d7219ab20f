"""The experiment's steps as one Dask graph: ``Workers`` submits each job with the jobs it
waits for, and gathers results (``--jobs`` worker processes; 1: in this process, with no
cluster, each job run when it is gathered).

Each step the runner hands over (rendering and describing a capture, training a bank,
tracking a sequence, a model floor) reads its inputs from files and writes its own outputs,
and is seeded by its own name, so its result does not depend on the order, the process or
the number of workers. With more than one job the steps run on an embedded
``distributed.LocalCluster`` (``tools/batch/cluster.py``: one single-threaded, BLAS-pinned
worker process per job), or on the cluster of ``scheduler``: a bank starts as soon as its
training captures are described, a track as soon as its bank is trained.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from typing import Any, Self

__all__ = ["Job", "Workers"]


class Job:
    """A job of this process, run when its result is first asked for (after the jobs it
    waits for), so that ``gather`` runs the jobs in the order a loop over them would and a
    phase's time is its own; an exception propagates at once."""

    def __init__(self, fn: Callable[..., Any], args: tuple, after: Sequence[Job]) -> None:
        self._call: tuple | None = (fn, args, tuple(after))
        self._value: Any = None

    def exception(self) -> None:
        return None

    def result(self) -> Any:
        if self._call is not None:
            fn, args, after = self._call
            for job in after:
                job.result()
            self._value = fn(*args)
            self._call = None
        return self._value


def _call(fn: Callable[..., Any], args: tuple, *after: Any) -> Any:
    """``fn(*args)`` once the jobs ``after`` are done (Dask passes their results, unused)."""
    return fn(*args)


class Workers:
    """The experiment's engine for the length of a ``with`` block.

    ``submit(fn, *args, after=jobs)``: a job ``fn(*args)`` that starts once the jobs
    ``after`` have finished; ``gather(jobs)``: their results in order, the first exception
    raised once all of them are done (in this process: at once, the later jobs not run); ``map(fn, calls)``: both, for independent calls.
    """

    def __init__(self, jobs: int, scheduler: str | None = None) -> None:
        if int(jobs) < 1:
            raise ValueError(f"the experiment needs at least one job, got {jobs}")
        self.jobs = int(jobs)
        self.scheduler = scheduler
        self._client: Any = None
        self._stack = contextlib.ExitStack()

    @property
    def parallel(self) -> bool:
        """True when the jobs run in worker processes (not in this one)."""
        return self.jobs > 1 or self.scheduler is not None

    def __enter__(self) -> Self:
        if self.parallel:
            from hulltrack.tools.batch.cluster import open_client

            self._client = self._stack.enter_context(open_client(self.scheduler, self.jobs))
        return self

    def __exit__(self, *exc: object) -> None:
        self._client = None
        self._stack.close()

    def submit(self, fn: Callable[..., Any], *args: Any, after: Sequence[Any] = ()) -> Any:
        if self._client is None:
            return Job(fn, args, after)
        return self._client.submit(_call, fn, args, *after, pure=False)

    def gather(self, jobs: Sequence[Any]) -> list[Any]:
        if self._client is not None:
            from distributed import wait

            wait(list(jobs))
        first = next((e for e in (j.exception() for j in jobs) if e is not None), None)
        if first is not None:
            raise first
        return [j.result() for j in jobs]

    def map(self, fn: Callable[..., Any], calls: Sequence[tuple]) -> list[Any]:
        return self.gather([self.submit(fn, *call) for call in calls])

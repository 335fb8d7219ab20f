"""The batch's engine: a dask.distributed client on an embedded LocalCluster or on an
existing scheduler.

The embedded cluster has one worker process per core with one thread each, and the numeric
libraries of every worker are pinned to one thread (``PINNED_ENV``, set before the worker
imports numpy; torch's count is set by each task, ``tasks.TORCH_THREADS``): n workers then
use n cores, instead of n x cores threads fighting over them. The libraries whose own thread
pools are set in the process, not by the environment (OpenCV's, the carver's), are pinned
by ``threads.PinThreads``, a worker plugin every client of ``open_client`` registers: on the
embedded cluster and on one reached by ``scheduler`` alike, and on workers that join or
restart later. The rest of a scheduler's cluster is configured by whoever started it
(docs/scale_out.md).
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator
from typing import Any

__all__ = ["PINNED_ENV", "WORKER_CONFIG", "dashboard_link", "default_workers", "open_client"]

WORKER_CONFIG = {
    # Dask's default (65536) makes glibc hand every freed block above 64 KB back to the
    # kernel: the carving allocates and frees ~10 MB arrays per frame, and each one then
    # page-faults in fresh memory. Measured on a 32-frame capture: 13.4 s of CPU in a worker
    # with the default, 4.2 s without, 3.7 s in a plain process.
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    # the statistical profiler samples every task's stack under the GIL; nobody reads it
    "distributed.worker.profile.enabled": False,
}
"""The Dask settings of the embedded cluster's workers."""

PINNED_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
              "NUMEXPR_NUM_THREADS": "1", "VECLIB_MAXIMUM_THREADS": "1"}
"""The thread counts of OpenMP and the BLAS libraries in every embedded worker."""


def _pinned(client: Any) -> Any:
    from hulltrack.tools.batch.threads import PinThreads  # imports distributed

    client.register_plugin(PinThreads())
    return client


def default_workers() -> int:
    """One worker per core this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def open_client(scheduler: str | None = None, workers: int | None = None,
                quiet: bool = True) -> Iterator[Any]:
    """A ``distributed.Client`` for the length of the block.

    ``scheduler``: the address of a running scheduler (``tcp://host:8786``) to attach to;
    None: start an embedded LocalCluster of ``workers`` (default: one per core) processes on
    127.0.0.1, its dashboard on a free port, closed at the end. ``quiet``: only the cluster's
    errors are logged (a restarted worker is reported by the batch itself). Either way its
    workers get ``PinThreads``.
    """
    from distributed import Client, LocalCluster

    if scheduler is not None:
        with Client(scheduler) as client:
            yield _pinned(client)
        return
    n = default_workers() if workers is None else int(workers)
    if n < 1:
        raise ValueError(f"a batch needs at least one worker, got {n}")
    import dask

    with dask.config.set(WORKER_CONFIG), \
            LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                         dashboard_address=":0", env=dict(PINNED_ENV),
                         silence_logs=logging.ERROR if quiet else logging.WARNING) as cluster, \
            Client(cluster) as client:
        yield _pinned(client)


def dashboard_link(client: Any) -> str | None:
    """The dashboard's address, None when the scheduler serves none (bokeh not installed)."""
    try:
        link = client.dashboard_link
    except (KeyError, AttributeError):
        return None
    return link or None

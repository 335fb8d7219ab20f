"""``PinThreads``: the worker plugin that pins the thread pools a library sets in-process.

The environment (``cluster.PINNED_ENV``) pins OpenMP and the BLAS libraries before a worker
imports them, and each task pins torch (``tasks.TORCH_THREADS``); two pools are set by a call
in the process instead, and this plugin makes that call once in every worker, before its
first task. Its own module because it subclasses ``distributed.WorkerPlugin``: the command
line imports ``cluster`` without importing Dask.
"""

from __future__ import annotations

from typing import Any

from distributed import WorkerPlugin

__all__ = ["PinThreads"]


class PinThreads(WorkerPlugin):
    """One OpenCV thread and one carver thread in every worker of the client's cluster.

    A worker runs one task per thread and the embedded cluster one worker per core, so a
    library's own threads only compete with the other workers for the cores. Measured with
    ``bench/batch.py`` (8 captures, 16 frames, 4 cameras): the carver's pool (2 threads,
    ``recon.hull.set_carver_threads``) did 2.15 of a worker's 5.16 CPU-s, next to the task's
    own 2.74 s, and OpenCV's pool (one thread per core) 0.10 s. Results do not depend on
    either count. ``idempotent``: registering it again (a second batch on one scheduler) is
    a no-op; the scheduler hands it to workers that join or restart later.
    """

    name = "hulltrack-pin-threads"
    idempotent = True

    def setup(self, worker: Any) -> None:
        """Pin the pools (the worker's first task has not run yet)."""
        import cv2

        from hulltrack.recon.hull import set_carver_threads

        cv2.setNumThreads(1)
        set_carver_threads(1)

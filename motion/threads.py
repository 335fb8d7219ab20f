"""``torch_threads``: torch's intra-op thread count for one block, restored after; and
``single_threaded``: torch and the BLAS / OpenMP libraries at one thread for a block.

Torch's thread count is process-global; setting it and forgetting to restore it changes the
speed of everything that runs after. Every place that wants a count uses this context manager
instead of ``torch.set_num_threads``. The BLAS thread count can change results in the last
bits (numpy's LAPACK, e.g. ``eigh`` in a GPDM's PCA start, splits its work by thread), so a
step that must give the same bits in this process as in a one-thread Dask worker runs under
``single_threaded`` (measured: the quick experiment's tables with 1 and 2 workers differed in
18 cells, up to 7 mm on one M1 row, until the in-process run was pinned).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from threadpoolctl import threadpool_limits

__all__ = ["single_threaded", "torch_threads"]


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``n`` torch threads (None: leave torch's setting as it is)."""
    if n is None:
        yield
        return
    if int(n) < 1:
        raise ValueError(f"torch thread count must be >= 1, got {n}")
    before = torch.get_num_threads()
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


@contextlib.contextmanager
def single_threaded() -> Iterator[None]:
    """Run the block with one torch thread and one BLAS / OpenMP thread (restored after), as
    the Dask workers of ``tools.batch`` run (``PINNED_ENV``)."""
    with torch_threads(1), threadpool_limits(limits=1):
        yield

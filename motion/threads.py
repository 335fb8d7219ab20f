"""``torch_threads``: torch's intra-op thread count for one block, restored after.

Torch's thread count is process-global; setting it and forgetting to restore it changes the
speed (never the results) of everything that runs after. Every place that wants a count uses
this context manager instead of ``torch.set_num_threads``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

__all__ = ["torch_threads"]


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

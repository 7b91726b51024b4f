"""Process-wide torch settings, scoped, so that in-process callers (demo, tests) get them back."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch

__all__ = ["torch_threads"]


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` intra-op CPU threads (0 = leave as is), then restore.

    On a shared 2-core machine one thread was tens of times faster than two under load
    (spin-waiting threads oversubscribe the cores), so tests and smoke runs use 1.
    """
    before = torch.get_num_threads()
    if n > 0:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)

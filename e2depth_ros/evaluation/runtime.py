"""How the offline drivers run the network: their shared options, and torch settings scoped to a run."""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["add_runtime_arguments", "torch_threads"]


def add_runtime_arguments(parser: argparse.ArgumentParser) -> None:
    """``--precision``, ``--device`` and ``--threads``, as replay and evaluate take them."""
    parser.add_argument(
        "--precision", default="fp32", help="fp32 (reference), auto (by CPU features, as the node) or a fast path"
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch default)")


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` intra-op CPU threads (0 = leave as is), then restore.

    On a shared 2-core machine one thread was tens of times faster than two under load
    (spin-waiting threads oversubscribe the cores), so tests and smoke runs use 1.
    """
    import torch  # here, so that the CLIs' --help does not wait for it

    before = torch.get_num_threads()
    if n > 0:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)

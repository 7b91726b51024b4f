"""torchrun / DistributedDataParallel plumbing: process group, device per rank, collectives.

``torchrun`` sets ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK`` and the rendezvous address;
:func:`init_distributed` reads them and joins the process group (gloo on CPU, nccl on
CUDA).  Without them (a plain ``e2depth train``) it returns a single-rank context and
touches nothing, so one process behaves exactly as before.  Multi-node runs use
torchrun's own rendezvous flags (``--nnodes``, ``--node-rank``, ``--rdzv-endpoint``).
"""

from __future__ import annotations

import datetime
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import distributed as dist

from e2depth_ros.errors import ConfigError

__all__ = ["DistContext", "init_distributed", "launched_by_torchrun"]

log = logging.getLogger(__name__)


def launched_by_torchrun() -> bool:
    return "RANK" in os.environ and "WORLD_SIZE" in os.environ and "LOCAL_RANK" in os.environ


@dataclass
class DistContext:
    """This process's place in the run; ``world_size == 1`` means no process group."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")  # noqa: RUF009 - an immutable default
    backend: str = ""

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0 alone validates, logs and writes files."""
        return self.rank == 0

    def barrier(self) -> None:
        if self.distributed:
            if self.backend == "nccl":
                dist.barrier(device_ids=[self.device.index or 0])
            else:
                dist.barrier()

    def mean(self, values: Sequence[float]) -> list[float]:
        """The mean over ranks of each value (the value itself on one rank)."""
        if not self.distributed:
            return list(values)
        t = torch.tensor(list(values), dtype=torch.float64, device=self.device)
        dist.all_reduce(t)
        return (t / self.world_size).tolist()

    def broadcast_object(self, obj: object) -> object:
        """Rank 0's ``obj`` on every rank (e.g. a decision only rank 0 can make)."""
        if not self.distributed:
            return obj
        box = [obj]
        dist.broadcast_object_list(box, src=0, device=self.device if self.backend == "nccl" else None)
        return box[0]

    def shutdown(self) -> None:
        if self.distributed and dist.is_initialized():
            dist.destroy_process_group()


def init_distributed(device: str, *, timeout_s: float = 3600.0) -> DistContext:
    """Join the torchrun process group if launched by torchrun, else a single-rank context.

    ``device`` is the ``--device`` argument: ``cpu`` gives gloo; ``cuda`` gives nccl with
    ``cuda:LOCAL_RANK`` per rank (an explicit ``cuda:N`` is refused under torchrun,
    since every rank would pick the same GPU).  ``timeout_s`` bounds how long ranks wait
    at a barrier for rank 0 (validation and checkpoints happen on rank 0 alone).
    """
    wanted = torch.device(device)
    if not launched_by_torchrun() or int(os.environ["WORLD_SIZE"]) == 1:
        return DistContext(device=wanted)
    rank, world, local = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"]), int(os.environ["LOCAL_RANK"])
    if wanted.type == "cuda":
        if wanted.index is not None:
            msg = f"--device {device} under torchrun: use --device cuda (each rank takes cuda:LOCAL_RANK)"
            raise ConfigError(msg)
        if local >= torch.cuda.device_count():
            msg = f"local rank {local} but only {torch.cuda.device_count()} CUDA devices"
            raise ConfigError(msg)
        wanted = torch.device("cuda", local)
        torch.cuda.set_device(wanted)
        backend = "nccl"
    elif wanted.type == "cpu":
        backend = "gloo"
    else:
        msg = f"distributed training supports cpu (gloo) and cuda (nccl), not {device!r}"
        raise ConfigError(msg)
    dist.init_process_group(backend=backend, timeout=datetime.timedelta(seconds=timeout_s))
    log.info("rank %d of %d (local %d) on %s, backend %s", rank, world, local, wanted, backend)
    return DistContext(rank, world, local, wanted, backend)

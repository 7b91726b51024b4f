"""Which clips each rank trains on: ``DistributedSampler`` semantics with a resumable position.

Every epoch has one order of all clips (a permutation seeded by ``seed + epoch``, the
same on every rank); one optimiser step consumes the next ``world_size * batch`` slots
of it, rank ``r`` taking slots ``r, r + W, r + 2W, ...`` as ``DistributedSampler`` does.
The data position is therefore one number, the first unconsumed slot, and it means
the same thing for any number of ranks: a run stopped at step k and resumed on another
world size (same global batch) continues with exactly the clips it would have seen.

Why not ``torch.utils.data.DistributedSampler`` itself: it cannot start mid-epoch, so a
resumed run would repeat or skip clips, and its padding depends on the world size.
The incomplete last global batch of an epoch is dropped (every step is a full batch on
every rank); a dataset smaller than one global batch repeats its permutation.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import torch

from e2depth_ros.errors import ConfigError

__all__ = ["ClipSampler", "DataPosition"]


@dataclass
class DataPosition:
    """Where the data stream stands: ``epoch`` and the first unconsumed ``slot`` of its order."""

    epoch: int = 0
    slot: int = 0

    def to_dict(self) -> dict:
        return {"epoch": self.epoch, "slot": self.slot}

    @classmethod
    def from_dict(cls, doc: dict) -> DataPosition:
        return cls(int(doc["epoch"]), int(doc["slot"]))


class ClipSampler(torch.utils.data.Sampler):
    """Yields ``(clip, epoch, slot)`` for this rank from the current position to the end of the epoch.

    ``ClipDataset`` keys its augmentation by ``(epoch, slot)``, so a clip's crop and flip
    do not depend on the rank that draws it.  Call :meth:`advance` once per optimiser step.
    """

    def __init__(self, length: int, *, batch: int, rank: int = 0, world_size: int = 1, seed: int = 0) -> None:
        if length < 1 or batch < 1 or world_size < 1 or not 0 <= rank < world_size:
            msg = f"bad sampler: {length} clips, batch {batch}, rank {rank} of {world_size}"
            raise ConfigError(msg)
        self.length, self.batch, self.rank, self.world_size, self.seed = length, batch, rank, world_size, seed
        self.position = DataPosition()

    @property
    def global_batch(self) -> int:
        return self.batch * self.world_size

    @property
    def slots_per_epoch(self) -> int:
        """Slots used per epoch: whole global batches only (at least one)."""
        return max(1, self.length // self.global_batch) * self.global_batch

    def order(self, epoch: int) -> torch.Tensor:
        """The epoch's clip order, the same on every rank."""
        g = torch.Generator().manual_seed(self.seed + epoch)
        perm = torch.randperm(self.length, generator=g)
        if perm.numel() < self.slots_per_epoch:
            perm = perm.repeat(-(-self.slots_per_epoch // perm.numel()))
        return perm[: self.slots_per_epoch]

    def steps_left_in_epoch(self) -> int:
        return max(0, self.slots_per_epoch - self.position.slot) // self.global_batch

    def __iter__(self) -> Iterator[tuple[int, int, int]]:
        epoch, start = self.position.epoch, self.position.slot
        order = self.order(epoch)
        stop = start + self.steps_left_in_epoch() * self.global_batch
        for slot in range(start + self.rank, stop, self.world_size):
            yield int(order[slot]), epoch, slot

    def __len__(self) -> int:
        return self.steps_left_in_epoch() * self.batch

    def advance(self) -> None:
        """One optimiser step done: move past its global batch (into the next epoch at the end)."""
        self.position.slot += self.global_batch
        if self.position.slot + self.global_batch > self.slots_per_epoch:
            self.position = DataPosition(self.position.epoch + 1, 0)

    def seek(self, position: DataPosition) -> None:
        """Continue from a saved position; one past this epoch's last whole batch starts the next epoch."""
        self.position = DataPosition(position.epoch, position.slot)
        if self.position.slot + self.global_batch > self.slots_per_epoch:
            self.position = DataPosition(self.position.epoch + 1, 0)

    def position_after(self, steps: int) -> DataPosition:
        """Where a run that drew ``steps`` batches of this global size from the start would stand
        (for checkpoints of older versions, which recorded only the step)."""
        per_epoch = self.slots_per_epoch // self.global_batch
        return DataPosition(steps // per_epoch, (steps % per_epoch) * self.global_batch)

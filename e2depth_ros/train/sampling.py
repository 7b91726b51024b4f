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

A :class:`ShareMix` (``e2depth train --data-share``) replaces the uniform permutation by
one that gives each group of clips (one ``--data`` path) its share of the epoch's slots:
a group drawn more often than it has clips repeats whole permutations of itself, one drawn
less often contributes a fresh seeded subset each epoch.  The epoch keeps its length, so
positions, resumption and ranks work as above.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import torch

from e2depth_ros.errors import ConfigError

__all__ = ["ClipSampler", "DataPosition", "ShareMix"]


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


class ShareMix:
    """Shares of an epoch's slots per group of clips; ``groups[i]`` is clip ``i``'s group.

    ``shares`` holds one non-negative weight per group (normalised here); a group with a
    positive share must have clips.  Slots are apportioned by largest remainder, so the
    counts are exact and the same for every seed.
    """

    def __init__(self, groups: Sequence[int], shares: Sequence[float], names: Sequence[str] | None = None) -> None:
        names = list(names) if names is not None else [f"group {g}" for g in range(len(shares))]
        weights = [float(w) for w in shares]
        if len(names) != len(weights):
            msg = f"{len(weights)} shares for {len(names)} groups"
            raise ConfigError(msg)
        if any(not math.isfinite(w) or w < 0 for w in weights) or not sum(weights) > 0:
            msg = f"data shares must be finite, >= 0 and not all 0, got {weights}"
            raise ConfigError(msg)
        ids = torch.as_tensor(list(groups), dtype=torch.long)
        if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= len(weights)):
            msg = f"clip groups must lie in [0, {len(weights)}), got {int(ids.min())}..{int(ids.max())}"
            raise ConfigError(msg)
        self.members = [torch.nonzero(ids == g).flatten() for g in range(len(weights))]
        for name, w, m in zip(names, weights, self.members, strict=True):
            if w > 0 and m.numel() == 0:
                msg = f"{name} has a data share of {w} but no clip"
                raise ConfigError(msg)
        total = sum(weights)
        self.shares = [w / total for w in weights]
        self.names = names
        self.length = int(ids.numel())

    def counts(self, slots: int) -> list[int]:
        """Slots per group out of ``slots``: largest-remainder apportionment of the shares."""
        exact = [share * slots for share in self.shares]
        counts = [math.floor(x) for x in exact]
        by_remainder = sorted(range(len(exact)), key=lambda g: (counts[g] - exact[g], g))
        for g in by_remainder[: slots - sum(counts)]:
            counts[g] += 1
        return counts

    def draw(self, generator: torch.Generator) -> torch.Tensor:
        """One epoch's clips (``length`` of them, in random order) with the groups' shares."""
        parts = []
        for members, k in zip(self.members, self.counts(self.length), strict=True):
            if k == 0:
                continue
            reps = -(-k // members.numel())
            picks = torch.cat([torch.randperm(members.numel(), generator=generator) for _ in range(reps)])
            parts.append(members[picks[:k]])
        drawn = torch.cat(parts)
        return drawn[torch.randperm(drawn.numel(), generator=generator)]

    def describe(self) -> list[str]:
        """Per group: its share, its clips and how often each is drawn per epoch on average."""
        counts = self.counts(self.length)
        return [
            f"{name}: share {share:.3f}, {m.numel()} clips, {k / max(m.numel(), 1):.2f} draws per clip per epoch"
            for name, share, m, k in zip(self.names, self.shares, self.members, counts, strict=True)
        ]


class ClipSampler(torch.utils.data.Sampler):
    """Yields ``(clip, epoch, slot)`` for this rank from the current position to the end of the epoch.

    ``ClipDataset`` keys its augmentation by ``(epoch, slot)``, so a clip's crop and flip
    do not depend on the rank that draws it.  Call :meth:`advance` once per optimiser step.
    ``mix`` (of the same ``length``) draws each epoch by its shares instead of uniformly.
    """

    def __init__(
        self,
        length: int,
        *,
        batch: int,
        rank: int = 0,
        world_size: int = 1,
        seed: int = 0,
        mix: ShareMix | None = None,
    ) -> None:
        if length < 1 or batch < 1 or world_size < 1 or not 0 <= rank < world_size:
            msg = f"bad sampler: {length} clips, batch {batch}, rank {rank} of {world_size}"
            raise ConfigError(msg)
        if mix is not None and mix.length != length:
            msg = f"the data shares cover {mix.length} clips, the training set has {length}"
            raise ConfigError(msg)
        self.length, self.batch, self.rank, self.world_size, self.seed = length, batch, rank, world_size, seed
        self.mix = mix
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
        perm = torch.randperm(self.length, generator=g) if self.mix is None else self.mix.draw(g)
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

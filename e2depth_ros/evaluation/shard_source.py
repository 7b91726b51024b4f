"""A simulator shard (``events.npz`` + ``depth.npz`` + ``meta.json``) read like a ground-truth bag.

The simulator's validation sets are written as shards only (the training format), so
scoring them through replay needs a source with :class:`GroundTruthBag`'s reading side:
events arrive already decoded (:class:`EventChunk`, one per depth interval, fed to
``DepthPipeline.ingest_batch``) interleaved with the :class:`DepthImage` frames, and the
focal length comes from ``meta.json`` (the simulator's exact ``fx``).  Frame-synchronised
windows depend only on the depth stamps, so a shard scores exactly as its bag does.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from e2depth_ros.errors import BagError, ConfigError
from e2depth_ros.evaluation.bag import DepthImage, GroundTruthBag
from e2depth_ros.types import EventBatch

__all__ = ["SHARD_EVENTS", "EventChunk", "ShardGroundTruth", "is_shard", "open_ground_truth"]

#: ``events_type`` a shard source reports (its events need no decoder)
SHARD_EVENTS = "simulator shard"


@dataclass(frozen=True, slots=True)
class EventChunk:
    """Already decoded events, in time order."""

    batch: EventBatch


def is_shard(path: str | Path) -> bool:
    """True for a simulator sequence directory with its events, depth and meta files."""
    from e2depth_ros.sim.shards import DEPTH_FILE, EVENTS_FILE, META_FILE

    path = Path(path)
    return all((path / name).is_file() for name in (EVENTS_FILE, DEPTH_FILE, META_FILE))


class ShardGroundTruth:
    """The reading side of :class:`GroundTruthBag` over one shard (use as a context manager)."""

    events_type: str | None = None

    def __init__(self, path: str | Path) -> None:
        from e2depth_ros.sim.shards import load_sequence

        self.path = Path(path)
        try:
            self._seq = load_sequence(self.path)
        except ConfigError as err:
            raise BagError(str(err)) from err
        except (OSError, ValueError, KeyError) as err:  # a corrupted npz or meta.json
            msg = f"shard {str(self.path)!r} is corrupted: {type(err).__name__}: {err}"
            raise BagError(msg) from err
        order = np.argsort(self._seq.stamps_ns, kind="stable")
        self._stamps = np.asarray(self._seq.stamps_ns, np.int64)[order]
        self._depth = self._seq.depth_m[order]
        if np.any(np.diff(self._seq.events.t) < 0):
            msg = f"shard {str(self.path)!r}: events are not sorted by time"
            raise BagError(msg)

    def __enter__(self) -> ShardGroundTruth:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def camera_focal_px(self, topic: str = "") -> float | None:
        """The simulator's focal length (``fx`` of meta.json); ``topic`` is ignored."""
        fx = self._seq.meta.get("fx")
        return float(fx) if isinstance(fx, int | float) and fx > 0 else None

    def camera_principal_row(self, topic: str = "") -> tuple[float, int] | None:
        """The simulator's ``(cy, height)`` from meta.json; ``topic`` is ignored."""
        cy, height = self._seq.meta.get("cy"), self._seq.meta.get("height")
        if isinstance(cy, int | float) and isinstance(height, int) and 0 <= cy <= height:
            return float(cy), height
        return None

    def static_transforms(self, topic: str = "") -> list:
        """A shard records no transforms (its meta.json has the height: ``evaluate --ground-from-meta``)."""
        return []

    def focal_source(self, topic: str = "") -> str:
        return f"shard {self.path / 'meta.json'}"

    def depth_stamps(self) -> np.ndarray:
        return self._stamps.copy()

    def stream(self) -> Iterator[EventChunk | DepthImage]:
        """The events up to each depth stamp, then that frame; the events after the last one at the end."""
        events = self._seq.events
        ends = np.searchsorted(events.t, self._stamps, side="right")
        lo = 0
        for stamp, hi, depth in zip(self._stamps, ends, self._depth, strict=True):
            if hi > lo:
                yield EventChunk(events.slice(lo, int(hi)))
                lo = int(hi)
            yield DepthImage(int(stamp), np.asarray(depth, np.float32))
        if lo < len(events):
            yield EventChunk(events.slice(lo, len(events)))


def open_ground_truth(
    path: str | Path, *, events_topic: str, depth_topic: str, gt_path: str | Path | None = None
) -> GroundTruthBag | ShardGroundTruth:
    """A shard directory or a bag, whichever ``path`` is (the topics and a separate ``gt_path`` apply to bags)."""
    if is_shard(path):
        if gt_path is not None:
            msg = f"{str(path)!r} is a simulator shard, which holds its own ground truth: no separate ground-truth bag"
            raise BagError(msg)
        return ShardGroundTruth(path)
    return GroundTruthBag(path, events_topic=events_topic, depth_topic=depth_topic, gt_path=gt_path)

"""Shared value types of the pipeline (numpy only, no ROS, no torch).

Time is int64 nanoseconds of *sensor/event time* everywhere until voxelization.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = ["DepthFrame", "EventBatch", "Window"]


@dataclass(frozen=True, slots=True)
class EventBatch:
    """A contiguous, time-ordered run of events from one sensor.

    Attributes:
        x: (N,) uint16 column, 0 = left.
        y: (N,) uint16 row, 0 = top.
        t: (N,) int64 event time in ns.
        p: (N,) int8 polarity, -1 or +1.
        width: sensor width in pixels.
        height: sensor height in pixels.
        frame_id: optical frame of the camera, copied from the message header.
        stamp_ns: header stamp of the message the batch came from (host time for
            libcaer_driver, first-event time for MVSEC); not used for windowing.
        dropped: events the decoder discarded (e.g. outside the sensor geometry).
    """

    x: np.ndarray
    y: np.ndarray
    t: np.ndarray
    p: np.ndarray
    width: int
    height: int
    frame_id: str = ""
    stamp_ns: int = 0
    dropped: int = 0

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @classmethod
    def empty(cls, width: int, height: int, frame_id: str = "", stamp_ns: int = 0) -> EventBatch:
        """An event-free batch carrying geometry and header information."""
        return cls(
            x=np.empty(0, np.uint16),
            y=np.empty(0, np.uint16),
            t=np.empty(0, np.int64),
            p=np.empty(0, np.int8),
            width=width,
            height=height,
            frame_id=frame_id,
            stamp_ns=stamp_ns,
        )

    def slice(self, start: int, stop: int) -> EventBatch:
        """Events ``start:stop`` as views (no copy); ``dropped`` is not carried over."""
        return EventBatch(
            self.x[start:stop],
            self.y[start:stop],
            self.t[start:stop],
            self.p[start:stop],
            self.width,
            self.height,
            self.frame_id,
            self.stamp_ns,
        )

    @staticmethod
    def concat(batches: list[EventBatch]) -> EventBatch:
        """Concatenate batches of the same sensor; geometry and header from the last one."""
        if not batches:
            msg = "concat needs at least one batch"
            raise ValueError(msg)
        if len(batches) == 1:
            return batches[0]
        last = batches[-1]
        return EventBatch(
            np.concatenate([b.x for b in batches]),
            np.concatenate([b.y for b in batches]),
            np.concatenate([b.t for b in batches]),
            np.concatenate([b.p for b in batches]),
            last.width,
            last.height,
            last.frame_id,
            last.stamp_ns,
            sum(b.dropped for b in batches),
        )


class _EventBatchSlots:
    """EventBatch's slots without its frozen ``__setattr__``: :func:`new_event_batch` fills one, then retypes it."""

    __slots__ = EventBatch.__slots__


#: the fields :func:`new_event_batch` sets, in order (it steps aside when EventBatch's differ)
_BATCH_FIELDS = ("x", "y", "t", "p", "width", "height", "frame_id", "stamp_ns", "dropped")


def _event_batch_constructor() -> Callable[..., EventBatch]:
    """The fastest constructor equivalent to ``EventBatch(x, y, t, p, width, height, frame_id, stamp_ns, dropped)``.

    Why: decoders build one batch per message, and at driver rates (about
    1 kHz, often of a few events) the frozen dataclass ``__init__`` (one
    ``object.__setattr__`` per field) is a sizeable part of a small message's
    cost.  Plain attribute stores into a mutable twin of the same slot layout,
    then a ``__class__`` assignment, give the identical EventBatch in about a
    quarter of the time.  The dataclass does no validation, so nothing is
    skipped.  Used only while EventBatch has exactly :data:`_BATCH_FIELDS` as
    slots and no ``__post_init__`` (and the layouts are compatible); otherwise
    it is the dataclass constructor itself.
    """
    names = tuple(f.name for f in dataclasses.fields(EventBatch))
    if names != _BATCH_FIELDS or EventBatch.__slots__ != names or hasattr(EventBatch, "__post_init__"):
        return EventBatch
    new, twin, cls = object.__new__, _EventBatchSlots, EventBatch

    def construct(
        x: np.ndarray,
        y: np.ndarray,
        t: np.ndarray,
        p: np.ndarray,
        width: int,
        height: int,
        frame_id: str,
        stamp_ns: int,
        dropped: int,
    ) -> EventBatch:
        batch = new(twin)
        batch.x = x
        batch.y = y
        batch.t = t
        batch.p = p
        batch.width = width
        batch.height = height
        batch.frame_id = frame_id
        batch.stamp_ns = stamp_ns
        batch.dropped = dropped
        batch.__class__ = cls
        return batch

    try:
        construct(*(None,) * len(names))
    except TypeError:  # a layout CPython will not retype (e.g. EventBatch given another base class)
        return EventBatch
    return construct


#: ``new_event_batch(x, y, t, p, width, height, frame_id, stamp_ns, dropped)``: ``EventBatch(...)`` of all nine
#: fields, positional, built faster (the per-message constructor of the decoders)
new_event_batch = _event_batch_constructor()


@dataclass(frozen=True, slots=True)
class Window:
    """Events of one half-open time window ``[t_start_ns, t_end_ns)``.

    ``discontinuity`` is True when the stream jumped (time went backwards, a gap
    larger than the configured limit, a sensor-size change) right before this
    window: the recurrent state must be reset before stepping on it.
    """

    index: int
    t_start_ns: int
    t_end_ns: int
    events: EventBatch
    discontinuity: bool = False


@dataclass(frozen=True, slots=True)
class DepthFrame:
    """One network output: normalised log depth and metric depth (REP 118)."""

    stamp_ns: int
    log_depth: np.ndarray
    depth_m: np.ndarray
    frame_id: str = ""
    extras: dict = field(default_factory=dict)

"""Shared last step of every decoder: drop and count events outside the sensor geometry."""

from __future__ import annotations

import numpy as np

from e2depth_ros.types import EventBatch, new_event_batch

__all__ = ["in_sensor", "make_batch", "new_batch"]

#: ``new_batch(x, y, t, p, width, height, frame_id, stamp_ns, dropped)``: an EventBatch of already checked
#: fields, built without the frozen dataclass ``__init__`` (see :func:`e2depth_ros.types.new_event_batch`)
new_batch = new_event_batch


def in_sensor(
    x: np.ndarray, y: np.ndarray, t: np.ndarray, p: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """(x u16, y u16, t, p, dropped): the events with ``x < width`` and ``y < height``, and how many others.

    Out-of-geometry events are removed, never clamped into other pixels.  ``x``
    and ``y`` may be any integer dtype (wide ones are checked before the cast to u16).
    """
    n_out = 0
    # two max reductions are far cheaper than the masks, and events outside the sensor are rare
    if x.size and (int(x.max()) >= width or int(y.max()) >= height):
        keep = (x < width) & (y < height)
        n_out = int(x.size - np.count_nonzero(keep))
        x, y, t, p = (np.compress(keep, a) for a in (x, y, t, p))
    return x.astype(np.uint16, copy=False), y.astype(np.uint16, copy=False), t, p, n_out


def make_batch(
    x: np.ndarray,
    y: np.ndarray,
    t: np.ndarray,
    p: np.ndarray,
    width: int,
    height: int,
    frame_id: str,
    stamp_ns: int,
    dropped: int = 0,
) -> EventBatch:
    """An :class:`EventBatch` of the events inside the sensor (see :func:`in_sensor`).

    ``dropped`` is what the format decoder already discarded; the out-of-sensor
    count is added to it.  ``t`` and ``p`` are (N,) arrays in the batch dtypes (i64, i8).
    """
    x, y, t, p, n_out = in_sensor(x, y, t, p, width, height)
    return new_batch(x, y, t, p, int(width), int(height), frame_id, int(stamp_ns), int(dropped) + n_out)

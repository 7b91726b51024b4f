"""Shared last step of every decoder: drop and count events outside the sensor geometry."""

from __future__ import annotations

import numpy as np

from e2depth_ros.types import EventBatch

__all__ = ["make_batch"]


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
    """An :class:`EventBatch` of the events with ``x < width`` and ``y < height``.

    Out-of-geometry events are removed (never clamped into other pixels) and
    added to ``dropped`` on top of what the format decoder already discarded.
    ``t`` and ``p`` are (N,) arrays in the batch dtypes (i64, i8); ``x`` and
    ``y`` may be any integer dtype (wide ones are checked before the cast to u16).
    """
    n_out = 0
    # two max reductions are far cheaper than the masks, and events outside the sensor are rare
    if x.size and (int(x.max()) >= width or int(y.max()) >= height):
        keep = (x < width) & (y < height)
        n_out = int(x.size - np.count_nonzero(keep))
        x, y, t, p = (np.compress(keep, a) for a in (x, y, t, p))
    x = x.astype(np.uint16, copy=False)
    y = y.astype(np.uint16, copy=False)
    return EventBatch(x, y, t, p, int(width), int(height), frame_id, int(stamp_ns), int(dropped) + n_out)

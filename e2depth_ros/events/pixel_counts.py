"""Per-pixel tallies of a window's events: one flat ``bincount`` shared by every consumer.

The node's no-event mask, the point cloud's intensity and the events picture all ask the
same question of a batch (how many events hit each pixel, optionally weighted); events
outside ``0 <= x < width``, ``0 <= y < height`` are not counted (never wrapped into the
next row).
"""

from __future__ import annotations

import numpy as np

__all__ = ["pixel_event_counts"]


def pixel_event_counts(
    x: np.ndarray, y: np.ndarray, width: int, height: int, weights: np.ndarray | None = None
) -> np.ndarray:
    """(H, W) float64 events per pixel (or the sum of ``weights`` per pixel)."""
    xi, yi = np.asarray(x, dtype=np.int64), np.asarray(y, dtype=np.int64)
    inside = (xi >= 0) & (xi < width) & (yi >= 0) & (yi < height)
    w = None if weights is None else np.asarray(weights, dtype=np.float64)[inside]
    flat = np.bincount(yi[inside] * width + xi[inside], weights=w, minlength=width * height)
    return flat.reshape(height, width)

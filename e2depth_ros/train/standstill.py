"""Which frames of a sequence the camera stood still for, read off the ground-truth depth.

A clip that starts while the camera stands still shows the network only sensor noise
and moving objects, from a zero state: the static scene's depth is unobservable there,
and supervising it teaches the network to replace what its state remembers with a
prior as soon as motion stops.  Measured on the simulator's val346 set (variety 2):
37 % of its frames are stopped, and their error grows with the stop's length.
"""

from __future__ import annotations

import numpy as np

__all__ = ["STILL_TOLERANCE", "leading_still", "still_frames"]

#: a frame is "still" when the median relative depth change since the previous frame is below this
STILL_TOLERANCE = 1e-3


def still_frames(depth_m: np.ndarray, tolerance: float = STILL_TOLERANCE) -> np.ndarray:
    """(T,) bool for depth (T, H, W) with NaN/0 invalid: True where the median |d_t - d_{t-1}| / d_t < tolerance.

    The median ignores moving objects; frame 0 (nothing to compare with) and frames with
    no pixel valid in both are never still.
    """
    depth = np.asarray(depth_m, dtype=np.float32)
    still = np.zeros(len(depth), dtype=bool)
    for t in range(1, len(depth)):
        cur, prev = depth[t], depth[t - 1]
        valid = np.isfinite(cur) & np.isfinite(prev) & (cur > 0) & (prev > 0)
        if valid.any():
            still[t] = float(np.median(np.abs(cur[valid] - prev[valid]) / cur[valid])) < tolerance
    return still


def leading_still(still: np.ndarray, start: int, length: int) -> int:
    """How many frames of the clip ``[start, start + length)`` come before its first moving frame."""
    window = np.asarray(still[start : start + length], dtype=bool)
    moving = np.flatnonzero(~window)
    return int(moving[0]) if moving.size else len(window)

"""Which frames the camera stood still for, read off the ground-truth depth.

While the camera stands still, the events show only sensor noise and moving objects:
the static scene's depth must come from the network's memory.  Two users of that:

* evaluation splits a sequence's scores into moving and still frames
  (:class:`MotionScores`, ``e2depth evaluate``), because 37 % of the simulator's
  widened-world val346 frames are still and their error grows with the stop's length;
* training (``--supervise-from-motion``) gives no loss to a clip's frames before its
  first moving one: from a zero state their depth is unobservable, and supervising it
  teaches the network to replace what its state remembers with a prior.
"""

from __future__ import annotations

import math

import numpy as np

from e2depth_ros.evaluation.metrics import MetricAccumulator
from e2depth_ros.evaluation.summary import SUMMARY_KEYS, headline

__all__ = ["MOTION_STATES", "STILL_TOLERANCE", "MotionScores", "is_still", "leading_still", "still_frames"]

#: a frame is "still" when the median relative depth change since the previous frame is below this
STILL_TOLERANCE = 1e-3

#: the two kinds of frame :class:`MotionScores` reports
MOTION_STATES = ("moving", "still")


def is_still(previous_m: np.ndarray, depth_m: np.ndarray, tolerance: float = STILL_TOLERANCE) -> bool:
    """True when the median |d - d_prev| / d over pixels valid (finite, > 0) in both is below ``tolerance``.

    The median ignores moving objects; no pixel valid in both frames is never still.
    """
    cur, prev = np.asarray(depth_m, np.float32), np.asarray(previous_m, np.float32)
    valid = np.isfinite(cur) & np.isfinite(prev) & (cur > 0) & (prev > 0)
    if not valid.any():
        return False
    return float(np.median(np.abs(cur[valid] - prev[valid]) / cur[valid])) < tolerance


def still_frames(depth_m: np.ndarray, tolerance: float = STILL_TOLERANCE) -> np.ndarray:
    """(T,) bool for depth (T, H, W): :func:`is_still` against the previous frame; frame 0 never."""
    still = np.zeros(len(depth_m), dtype=bool)
    for t in range(1, len(depth_m)):
        still[t] = is_still(depth_m[t - 1], depth_m[t], tolerance)
    return still


def leading_still(still: np.ndarray, start: int, length: int) -> int:
    """How many frames of the clip ``[start, start + length)`` come before its first moving frame."""
    window = np.asarray(still[start : start + length], dtype=bool)
    moving = np.flatnonzero(~window)
    return int(moving[0]) if moving.size else len(window)


class MotionScores:
    """One sequence's metric-flavour scores, split into moving and still frames (in time order)."""

    def __init__(self, max_depth: float = 80.0) -> None:
        self._acc = {state: MetricAccumulator("metric", max_depth=max_depth) for state in MOTION_STATES}
        self._previous: np.ndarray | None = None

    def add(self, pred_m: np.ndarray, gt_m: np.ndarray) -> str:
        """Score the next frame; returns its state."""
        state = "still" if self._previous is not None and is_still(self._previous, gt_m) else "moving"
        self._acc[state].add(pred_m, gt_m)
        self._previous = np.asarray(gt_m)
        return state

    def result(self) -> dict[str, dict[str, float]]:
        """Per state its :data:`SUMMARY_KEYS` (NaN without frames) and ``frames``."""
        out = {}
        for state, acc in self._acc.items():
            values = headline({"metric": acc.result()}) if acc.frames else dict.fromkeys(SUMMARY_KEYS, math.nan)
            out[state] = {**values, "frames": float(acc.frames)}
        return out

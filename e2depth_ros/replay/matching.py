"""Pair predictions with ground-truth frames by event-time stamp, streaming and bounded.

The official evaluation pairs sorted files by index, which silently shifts every pair
after one missing frame.  Here each ground-truth frame takes the prediction whose
stamp is nearest, within ``tolerance_ns``.  Both streams arrive roughly in time order
(bag order); a ground-truth frame is resolved as soon as a prediction newer than
``stamp + tolerance`` has been seen (no better one can come), and predictions older
than ``retain_ns`` behind the newest are forgotten, so memory stays bounded on long bags.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from e2depth_ros.errors import ConfigError

__all__ = ["Match", "TimestampMatcher"]


@dataclass(frozen=True, slots=True)
class Match:
    """A ground-truth frame and the prediction chosen for it (both (H, W) metres)."""

    gt_stamp_ns: int
    pred_stamp_ns: int
    gt_m: np.ndarray
    pred_m: np.ndarray

    @property
    def offset_ns(self) -> int:
        """Prediction stamp minus ground-truth stamp."""
        return self.pred_stamp_ns - self.gt_stamp_ns


class TimestampMatcher:
    """Nearest-stamp matching of predictions to ground truth (see module docstring)."""

    def __init__(self, tolerance_ns: int, *, retain_ns: int = 5_000_000_000) -> None:
        if tolerance_ns < 0 or retain_ns < tolerance_ns:
            msg = f"need 0 <= tolerance_ns <= retain_ns, got {tolerance_ns} and {retain_ns}"
            raise ConfigError(msg)
        self.tolerance_ns = int(tolerance_ns)
        self.retain_ns = int(retain_ns)
        self._pred_stamps: list[int] = []
        self._preds: list[np.ndarray] = []
        self._gts: list[tuple[int, np.ndarray]] = []
        self._used: set[int] = set()
        self.matched = 0
        self.unmatched_gt = 0
        self.predictions = 0

    def add_prediction(self, stamp_ns: int, depth_m: np.ndarray) -> list[Match]:
        """Remember a prediction; returns the ground-truth frames it lets us resolve."""
        i = bisect.bisect_right(self._pred_stamps, stamp_ns)
        self._pred_stamps.insert(i, int(stamp_ns))
        self._preds.insert(i, depth_m)
        self.predictions += 1
        out = list(self._resolve(final=False))
        self._prune()
        return out

    def add_ground_truth(self, stamp_ns: int, depth_m: np.ndarray) -> list[Match]:
        """Queue a ground-truth frame; returns it matched at once when that is already decidable."""
        self._gts.append((int(stamp_ns), depth_m))
        return list(self._resolve(final=False))

    def finish(self) -> list[Match]:
        """Resolve every pending ground-truth frame at the end of the stream."""
        return list(self._resolve(final=True))

    @property
    def retained(self) -> int:
        """Predictions currently held in memory."""
        return len(self._preds)

    @property
    def unmatched_predictions(self) -> int:
        """Predictions never used by any ground-truth frame (e.g. fixed windows between frames)."""
        return self.predictions - len(self._used)

    def _resolve(self, *, final: bool) -> Iterator[Match]:
        newest = self._pred_stamps[-1] if self._pred_stamps else None
        keep = []
        for stamp, gt in self._gts:
            if not final and (newest is None or newest <= stamp + self.tolerance_ns):
                keep.append((stamp, gt))
                continue
            j = self._nearest(stamp)
            if j is None:
                self.unmatched_gt += 1
                continue
            self.matched += 1
            self._used.add(self._pred_stamps[j])
            yield Match(stamp, self._pred_stamps[j], gt, self._preds[j])
        self._gts = keep

    def _nearest(self, stamp: int) -> int | None:
        i = bisect.bisect_left(self._pred_stamps, stamp)
        best = None
        for j in (i - 1, i):
            if 0 <= j < len(self._pred_stamps):
                d = abs(self._pred_stamps[j] - stamp)
                if d <= self.tolerance_ns and (best is None or d < abs(self._pred_stamps[best] - stamp)):
                    best = j
        return best

    def _prune(self) -> None:
        horizon = self._pred_stamps[-1] - self.retain_ns
        if self._gts:
            horizon = min(horizon, min(s for s, _ in self._gts) - self.tolerance_ns)
        cut = bisect.bisect_left(self._pred_stamps, horizon)
        if cut:
            del self._pred_stamps[:cut]
            del self._preds[:cut]

"""One event window per ground-truth depth frame, for replay (``--sync frames``) and training.

Wraps :class:`~e2depth_ros.events.windowing.FrameSyncWindower` with the two choices both
drivers must make identically:

* the first frame gets a window too: the stream starts one median frame period before
  it (the windower alone would discard the events before the first stamp);
* frame stamps are registered lazily, just ahead of the events, so that a long bag
  with thousands of frames does not make every push scan all of them.

Window ``i`` covers ``(stamps[i-1], stamps[i]]``; in the half-open :class:`Window`
convention its end is ``stamps[i] + 1`` ns, which :meth:`FrameWindows.frame_stamp` undoes.
"""

from __future__ import annotations

import numpy as np

from e2depth_ros.errors import ConfigError
from e2depth_ros.types import EventBatch, Window

__all__ = ["FrameWindows"]


class FrameWindows:
    """Cut an event stream at known, increasing depth stamps ``(F,)`` int64 ns."""

    def __init__(self, stamps_ns: np.ndarray) -> None:
        from e2depth_ros.events.windowing import FrameSyncWindower

        stamps = np.asarray(stamps_ns, dtype=np.int64)
        if stamps.ndim != 1 or stamps.size == 0:
            msg = f"need a non-empty 1-D array of frame stamps, got shape {stamps.shape}"
            raise ConfigError(msg)
        if np.any(np.diff(stamps) <= 0):
            i = int(np.argmax(np.diff(stamps) <= 0))
            msg = f"frame stamps must strictly increase; stamp {i + 1} = {stamps[i + 1]} ns follows {stamps[i]} ns"
            raise ConfigError(msg)
        period = int(np.median(np.diff(stamps))) if stamps.size > 1 else 50_000_000
        self.stamps = stamps
        self._windower = FrameSyncWindower(start_ns=int(stamps[0]) - period)
        self._next = 0  # frames registered with the windower so far
        self._emitted = 0  # frames whose window has been returned

    @staticmethod
    def frame_stamp(window: Window) -> int:
        """The depth stamp a window belongs to (its inclusive end)."""
        return int(window.t_end_ns) - 1

    def _register_until(self, t_ns: int | None) -> None:
        stop = self.stamps.size if t_ns is None else int(np.searchsorted(self.stamps, t_ns, side="right")) + 1
        while self._next < min(stop, self.stamps.size):
            self._windower.push_frame(int(self.stamps[self._next]))
            self._next += 1

    def push(self, batch: EventBatch) -> list[Window]:
        """Add time-sorted events; returns the frame windows they completed."""
        if len(batch) == 0:
            return []
        self._register_until(int(batch.t[-1]))
        return self._count(self._windower.push(batch))

    def reset(self) -> None:
        """Drop pending events; the stream reopens at the first frame whose window was not yet returned.

        That frame gets no window (its events before the reset are gone, so a
        window would be silently partial); every later frame gets its own, so
        frames that were registered but not emitted before the reset are not lost.
        """
        from e2depth_ros.events.windowing import FrameSyncWindower

        self._windower = FrameSyncWindower()
        self._next = self._emitted

    def flush(self) -> list[Window]:
        """End of stream: the windows of every remaining frame (empty after the last event)."""
        self._register_until(None)
        return self._count(self._windower.flush())

    def _count(self, windows: list[Window]) -> list[Window]:
        """Advance past the returned windows' frames (stamps are unique, so the last one locates them all)."""
        if windows:
            self._emitted = int(np.searchsorted(self.stamps, self.frame_stamp(windows[-1]), side="right"))
        return windows

"""Event-time windowing: batches of any size and boundaries -> non-overlapping windows.

Contract (both windowers):

* Windows are half-open ``[t_start_ns, t_end_ns)`` on event (sensor) time, so
  an event exactly on a boundary belongs to the *later* window.
* Each window is emitted exactly once, as soon as the data proves it complete
  (an event at or after its end has arrived), or by :meth:`flush` at the end
  of a stream.  Splitting the same events into different batches gives the
  same windows.
* A stream break (time going backwards, a gap above ``max_gap_ns``, a change
  of sensor size) emits the pending window, restarts the grid at the new event
  time and marks the next window ``discontinuity=True`` so the recurrent state
  can be reset.  The first window of a stream is not marked.
* ``Window.index`` counts emitted windows (unique and increasing for the
  windower's lifetime).  Events must be time-sorted inside a batch; a
  decrease inside a batch is a break like one between batches.
"""

from __future__ import annotations

import numpy as np

from e2depth_ros.errors import ConfigError
from e2depth_ros.types import EventBatch, Window

__all__ = ["DEFAULT_MAX_GAP_NS", "DEFAULT_WINDOW_NS", "FixedDurationWindower", "FrameSyncWindower"]

DEFAULT_WINDOW_NS = 50_000_000
#: a silence longer than this restarts the stream, as the official DepthReconstructor does after 5 s
DEFAULT_MAX_GAP_NS = 5_000_000_000


def _segments(
    t: np.ndarray, last_t: int | None, max_gap_ns: int | None, break_at_start: bool
) -> list[tuple[int, int, bool]]:
    """Split sorted runs: ``(lo, hi, starts_with_break)`` per run of a batch's times ``t`` (N,) ns.

    A run starts with a break where time goes backwards (also relative to
    ``last_t``, the previous batch's last event) or steps by more than
    ``max_gap_ns``; ``break_at_start`` forces one at index 0 (sensor change).
    """
    prev = np.empty_like(t)
    prev[1:] = t[:-1]
    prev[0] = t[0] if last_t is None else last_t
    step = t - prev
    bad = step < 0
    if max_gap_ns is not None:
        bad |= step > max_gap_ns
    breaks = np.flatnonzero(bad).tolist()
    if break_at_start and (not breaks or breaks[0] != 0):
        breaks.insert(0, 0)
    starts = breaks if breaks and breaks[0] == 0 else [0, *breaks]
    ends = [*starts[1:], int(t.shape[0])]
    return [(lo, hi, lo in breaks) for lo, hi in zip(starts, ends, strict=True)]


class _Stream:
    """Bookkeeping shared by the windowers: window counter, pending discontinuity, geometry."""

    def __init__(self) -> None:
        self.windows_emitted = 0
        self.discontinuities = 0
        self.dropped_events = 0
        self._mark_next = False
        self._geometry: tuple[int, int, str] | None = None

    def _window(self, t_start: int, t_end: int, events: EventBatch) -> Window:
        window = Window(self.windows_emitted, int(t_start), int(t_end), events, self._mark_next)
        self.windows_emitted += 1
        self._mark_next = False
        return window

    def _empty(self) -> EventBatch:
        width, height, frame_id = self._geometry or (0, 0, "")
        return EventBatch.empty(width, height, frame_id)

    def _runs(self, batch: EventBatch, last_t: int | None, max_gap_ns: int | None) -> list[tuple[int, int, bool]]:
        """Count the batch's decoder drops and split it into sorted runs (see :func:`_segments`)."""
        self.dropped_events += batch.dropped
        if len(batch) == 0:
            return []
        geometry = (batch.width, batch.height, batch.frame_id)
        changed = self._geometry is not None and geometry[:2] != self._geometry[:2]
        self._geometry = geometry
        return _segments(batch.t, last_t, max_gap_ns, changed)


class FixedDurationWindower(_Stream):
    """Consecutive windows of ``window_ns`` aligned to ``start_ns`` (or the first event) + k * window_ns.

    Empty windows between events are emitted too (zero voxel grids keep the
    recurrent state stepping at the window rate), unless the silence exceeds
    ``max_gap_ns`` (None: never a break), which is a discontinuity.
    """

    def __init__(
        self,
        window_ns: int = DEFAULT_WINDOW_NS,
        max_gap_ns: int | None = DEFAULT_MAX_GAP_NS,
        start_ns: int | None = None,
    ) -> None:
        super().__init__()
        if window_ns <= 0:
            msg = f"window_ns must be > 0, got {window_ns}"
            raise ConfigError(msg)
        if max_gap_ns is not None and max_gap_ns < 0:
            msg = f"max_gap_ns must be >= 0 or None, got {max_gap_ns}"
            raise ConfigError(msg)
        self.window_ns = int(window_ns)
        self.max_gap_ns = max_gap_ns
        self.start_ns = start_ns
        self._anchor = start_ns
        self._start: int | None = None  # start of the pending window (None: no event yet)
        self._parts: list[EventBatch] = []
        self._last_t: int | None = None

    def reset(self) -> None:
        """Drop pending events and restart alignment at the next event (counters are kept)."""
        self._anchor = self.start_ns
        self._start = None
        self._parts = []
        self._last_t = None
        self._mark_next = False

    def push(self, batch: EventBatch) -> list[Window]:
        """Add a batch; return the windows it completed, oldest first."""
        out: list[Window] = []
        for lo, hi, is_break in self._runs(batch, self._last_t, self.max_gap_ns):
            if is_break and self._start is not None:
                out += self._restart(int(batch.t[lo]))
            self._extend(batch.slice(lo, hi), out)
        if len(batch):
            self._last_t = int(batch.t[-1])
        return out

    def flush(self) -> list[Window]:
        """End of stream: emit the pending partial window; the next push starts a new stream."""
        out = [] if self._start is None else [self._close()]
        self.reset()
        return out

    def _restart(self, t_new: int) -> list[Window]:
        out = [self._close()]
        self.discontinuities += 1
        self._mark_next = True
        self._anchor = t_new
        self._start = None
        return out

    def _close(self) -> Window:
        assert self._start is not None
        events = EventBatch.concat(self._parts) if self._parts else self._empty()
        self._parts = []
        return self._window(self._start, self._start + self.window_ns, events)

    def _extend(self, seg: EventBatch, out: list[Window]) -> None:
        """Add a time-sorted, gap-free segment, emitting every window an event reaches past."""
        w = self.window_ns
        t = seg.t
        if self._start is None:
            anchor = int(t[0]) if self._anchor is None else self._anchor
            self._anchor = anchor
            self._start = anchor + ((int(t[0]) - anchor) // w) * w
        n_new = (int(t[-1]) - self._start) // w  # windows completed by this segment
        if n_new <= 0:
            self._parts.append(seg)
            return
        ends = self._start + w * np.arange(1, n_new + 1, dtype=np.int64)
        cuts = np.searchsorted(t, ends, side="left")
        self._parts.append(seg.slice(0, int(cuts[0])))
        out.append(self._close())
        for k in range(1, n_new):
            self._start += w
            out.append(self._window(self._start, self._start + w, seg.slice(int(cuts[k - 1]), int(cuts[k]))))
        self._start += w
        self._parts = [seg.slice(int(cuts[-1]), len(seg))]


class FrameSyncWindower(_Stream):
    """One window per ground-truth frame, covering the events in ``(previous stamp, this stamp]``.

    For replay and training synchronised to depth stamps.  In the half-open
    :class:`Window` convention that is ``[prev + 1, stamp + 1)`` ns.  Frames and
    events may arrive interleaved in any order of calls; a frame's window is
    emitted once an event later than its stamp has arrived, or by :meth:`flush`.
    Without ``start_ns`` the first frame only opens the stream (it has no
    previous stamp) and events up to it are discarded.  A frame stamp not
    after the previous one, or events going backwards, restart the stream.
    """

    def __init__(self, start_ns: int | None = None) -> None:
        super().__init__()
        self.start_ns = start_ns
        self.events_discarded = 0
        self.reset()

    def reset(self) -> None:
        """Drop pending events and frames; the stream restarts (counters are kept)."""
        self._prev: int | None = self.start_ns
        self._frames: list[int] = []
        self._parts: list[EventBatch] = []
        self._last_t: int | None = None
        self._last_frame: int | None = self.start_ns
        self._mark_next = False

    def push_frame(self, stamp_ns: int) -> list[Window]:
        """Register a ground-truth frame stamp; returns windows that became complete."""
        stamp_ns = int(stamp_ns)
        if self._last_frame is not None and stamp_ns <= self._last_frame:
            self._restart()
        self._last_frame = stamp_ns
        if self._prev is None:
            self._prev = stamp_ns
        else:
            self._frames.append(stamp_ns)
        return self._emit_ready(final=False)

    def push(self, batch: EventBatch) -> list[Window]:
        """Add events; returns the frame windows they completed."""
        out: list[Window] = []
        for lo, hi, is_break in self._runs(batch, self._last_t, None):
            if is_break:
                self._restart()
            self._parts.append(batch.slice(lo, hi))
            self._last_t = int(batch.t[hi - 1])
            out += self._emit_ready(final=False)
        return out

    def flush(self) -> list[Window]:
        """End of stream: emit every registered frame's window with the events seen so far."""
        out = self._emit_ready(final=True)
        self.events_discarded += sum(len(p) for p in self._parts)
        self.reset()
        return out

    def _restart(self) -> None:
        self.events_discarded += sum(len(p) for p in self._parts)
        self.discontinuities += 1
        self._prev = None  # the next frame reopens the stream (start_ns only applies to the first)
        self._frames = []
        self._parts = []
        self._last_t = None
        self._last_frame = None
        self._mark_next = True

    def _emit_ready(self, final: bool) -> list[Window]:
        if self._prev is None or not self._frames:
            return []
        ready = self._frames if final else [s for s in self._frames if self._last_t is not None and self._last_t > s]
        if not ready:
            return []
        events = EventBatch.concat(self._parts) if self._parts else self._empty()
        t = events.t
        first = int(np.searchsorted(t, self._prev, side="right"))
        self.events_discarded += first
        out: list[Window] = []
        lo = first
        for stamp in ready:
            hi = int(np.searchsorted(t, stamp, side="right"))
            out.append(self._window(self._prev + 1, stamp + 1, events.slice(lo, hi)))
            self._prev, lo = stamp, hi
        self._frames = self._frames[len(ready) :]
        self._parts = [events.slice(lo, len(events))] if lo < len(events) else []
        return out

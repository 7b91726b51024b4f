"""FrameWindows: one window per depth frame, exactly once, also across a reset."""

from __future__ import annotations

import numpy as np

from e2depth_ros.evaluation.frame_windows import FrameWindows
from e2depth_ros.types import EventBatch

STAMPS = np.arange(1, 11, dtype=np.int64) * 1_000_000  # 10 frames, 1 ms apart


def events(t: np.ndarray) -> EventBatch:
    n = t.size
    return EventBatch(np.zeros(n, np.uint16), np.zeros(n, np.uint16), t.astype(np.int64), np.ones(n, np.int8), 4, 3)


def stream() -> np.ndarray:
    """One event every 10 µs from the start of the first window to past the last stamp."""
    return np.arange(0, 10_500_000, 10_000, dtype=np.int64) + 5_000


def test_every_frame_gets_its_window_once_whatever_the_batch_boundaries():
    t = stream()
    cuts = np.sort(np.random.default_rng(0).choice(t.size, 17, replace=False))
    clock = FrameWindows(STAMPS)
    windows = [w for part in np.split(t, cuts) for w in clock.push(events(part))] + clock.flush()
    assert [FrameWindows.frame_stamp(w) for w in windows] == STAMPS.tolist()
    for w, prev in zip(windows, [0, *STAMPS[:-1]], strict=True):
        want = t[(t > prev) & (t <= FrameWindows.frame_stamp(w))]
        np.testing.assert_array_equal(w.events.t, want)


def test_reset_reopens_at_the_first_frame_not_yet_emitted():
    """Frames registered before the reset but not emitted are not lost: the first reopens the stream."""
    t = stream()
    clock = FrameWindows(STAMPS)
    before = clock.push(events(t[t < 3_500_000]))  # frames 1-3 emitted; frame 4 registered, still open
    assert [FrameWindows.frame_stamp(w) for w in before] == STAMPS[:3].tolist()
    clock.reset()
    after = clock.push(events(t[t >= 3_600_000])) + clock.flush()
    # frame 4 only reopens the stream (its events before the reset are gone); frames 5-10 all follow
    assert [FrameWindows.frame_stamp(w) for w in after] == STAMPS[4:].tolist()
    first = after[0].events.t
    assert first.min() > STAMPS[3] and first.max() <= STAMPS[4]

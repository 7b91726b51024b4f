"""Windowing contract under adversarial batch boundaries; frame-synchronised windows and FrameWindows."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from e2depth_ros.errors import ConfigError
from e2depth_ros.evaluation.frame_windows import FrameWindows
from e2depth_ros.events.windowing import FixedDurationWindower, FrameSyncWindower
from e2depth_ros.types import EventBatch


def batch(t, width=8, height=6) -> EventBatch:
    t = np.asarray(t, np.int64)
    n = t.shape[0]
    return EventBatch(
        np.arange(n, dtype=np.uint16) % width, np.zeros(n, np.uint16), t, np.ones(n, np.int8), width, height, "cam"
    )


def summary(windows):
    return [(w.index, w.t_start_ns, w.t_end_ns, w.events.t.tolist(), w.discontinuity) for w in windows]


def run(windower, batches):
    out = []
    for b in batches:
        out += windower.push(b)
    return out + windower.flush()


def test_boundary_event_belongs_to_later_window_and_empty_windows_are_emitted():
    w = FixedDurationWindower(10, max_gap_ns=None)
    out = w.push(batch([100, 109, 110, 139]))
    assert summary(out) == [(0, 100, 110, [100, 109], False), (1, 110, 120, [110], False), (2, 120, 130, [], False)]
    assert summary(w.flush()) == [(3, 130, 140, [139], False)]
    assert w.windows_emitted == 4


def test_window_is_emitted_as_soon_as_an_event_reaches_its_end():
    w = FixedDurationWindower(10)
    assert w.push(batch([0, 5])) == []
    assert w.push(batch([9])) == []
    assert summary(w.push(batch([10]))) == [(0, 0, 10, [0, 5, 9], False)]


def test_start_ns_aligns_the_grid():
    w = FixedDurationWindower(10, start_ns=3)
    assert summary(run(w, [batch([27, 33])])) == [(0, 23, 33, [27], False), (1, 33, 43, [33], False)]


@pytest.mark.parametrize("seed", range(5))
def test_any_split_gives_the_same_windows(seed):
    rng = np.random.default_rng(seed)
    t = rng.integers(0, 1_000, 400)
    t[50:60] = t[49]  # equal times straddling cuts
    t[200:203] = 500  # events exactly on a boundary
    t = np.sort(t)
    t[300:] += 400  # a silent stretch: empty windows
    whole = summary(run(FixedDurationWindower(50, max_gap_ns=None), [batch(t)]))
    singles = summary(run(FixedDurationWindower(50, max_gap_ns=None), [batch(t[i : i + 1]) for i in range(len(t))]))
    cuts = np.unique(np.concatenate([[0, len(t)], rng.integers(0, len(t), 30)]))
    pieces = [batch(t[a:b]) for a, b in itertools.pairwise(cuts)]
    pieces.insert(3, batch([]))
    split = summary(run(FixedDurationWindower(50, max_gap_ns=None), pieces))
    assert whole == singles == split
    assert sum(len(w[3]) for w in whole) == len(t)
    assert [w[1] for w in whole] == list(range(whole[0][1], whole[-1][1] + 1, 50))  # contiguous, each once


def test_one_huge_batch_spanning_many_windows():
    t = np.arange(0, 1_000_000, 7)
    out = run(FixedDurationWindower(1000, max_gap_ns=None), [batch(t)])
    assert len(out) == 1000
    assert all(len(w.events) in (142, 143) for w in out[:-1])
    assert np.array_equal(np.concatenate([w.events.t for w in out]), t)


def test_gap_beyond_limit_is_a_discontinuity_and_restarts_the_grid():
    w = FixedDurationWindower(10, max_gap_ns=25)
    out = run(w, [batch([3, 5, 13]), batch([38]), batch([200, 205, 215])])
    assert summary(out) == [
        (0, 3, 13, [3, 5], False),
        (1, 13, 23, [13], False),
        (2, 23, 33, [], False),
        (3, 33, 43, [38], False),
        (4, 200, 210, [200, 205], True),
        (5, 210, 220, [215], False),
    ]
    assert w.discontinuities == 1


def test_time_going_backwards_inside_and_between_batches():
    w = FixedDurationWindower(10)
    out = run(w, [batch([50, 52, 61, 40, 41]), batch([30])])
    assert summary(out) == [
        (0, 50, 60, [50, 52], False),
        (1, 60, 70, [61], False),
        (2, 40, 50, [40, 41], True),
        (3, 30, 40, [30], True),
    ]
    assert w.discontinuities == 2


def test_sensor_size_change_is_a_discontinuity():
    w = FixedDurationWindower(10)
    out = run(w, [batch([0, 4]), batch([6], width=16)])
    assert [(x.t_start_ns, x.discontinuity, x.events.width) for x in out] == [(0, False, 8), (6, True, 16)]


def test_reset_and_flush_start_a_new_stream():
    w = FixedDurationWindower(10)
    w.push(batch([0, 5]))
    w.reset()
    assert summary(run(w, [batch([1000, 1001])])) == [(0, 1000, 1010, [1000, 1001], False)]
    assert w.flush() == []
    with pytest.raises(ConfigError, match="window_ns must be > 0, got 0"):
        FixedDurationWindower(0)


def test_frame_sync_windows_cover_previous_to_this_stamp():
    f = FrameSyncWindower()
    out = f.push_frame(100)  # opens the stream
    out += f.push(batch([90, 100, 101, 150]))
    out += f.push_frame(150)
    assert out == []  # no event after 150 yet
    out += f.push(batch([151]))
    out += f.push_frame(160) + f.push_frame(200)
    out += f.push(batch([199, 200, 201]))
    assert summary(out) == [
        (0, 101, 151, [101, 150], False),
        (1, 151, 161, [151], False),
        (2, 161, 201, [199, 200], False),
    ]
    assert summary(f.flush()) == []
    assert f.events_discarded == 3  # 90, 100 before the first frame; 201 after the last


def test_frame_sync_split_invariance_and_flush():
    rng = np.random.default_rng(3)
    t = np.sort(rng.integers(0, 1000, 300))
    frames = [0, 120, 250, 250 + 333, 999]

    def feed(pieces):
        f = FrameSyncWindower()
        out = []
        for s in frames:
            out += f.push_frame(s)
        for p in pieces:
            out += f.push(p)
        return summary(out + f.flush())

    whole = feed([batch(t)])
    assert whole == feed([batch(t[i : i + 1]) for i in range(len(t))])
    assert [w[2] for w in whole] == [121, 251, 584, 1000]
    assert sum(len(w[3]) for w in whole) == int((t > 0).sum())


def test_frame_sync_stamp_going_back_restarts():
    f = FrameSyncWindower(start_ns=0)
    out = f.push(batch([5, 15])) + f.push_frame(10) + f.push_frame(8) + f.push_frame(20)
    out += f.push(batch([25]))
    assert summary(out) == [(0, 1, 11, [5], False), (1, 9, 21, [], True)]
    assert f.discontinuities == 1


#: FrameWindows (replay and training): 10 depth frames, 1 ms apart
FRAME_STAMPS = np.arange(1, 11, dtype=np.int64) * 1_000_000  # 10 frames, 1 ms apart


def frame_stream() -> np.ndarray:
    """One event every 10 µs from the start of the first window to past the last stamp."""
    return np.arange(0, 10_500_000, 10_000, dtype=np.int64) + 5_000


def test_frame_windows_give_every_frame_its_window_once_whatever_the_batch_boundaries():
    t = frame_stream()
    cuts = np.sort(np.random.default_rng(0).choice(t.size, 17, replace=False))
    clock = FrameWindows(FRAME_STAMPS)
    windows = [w for part in np.split(t, cuts) for w in clock.push(batch(part))] + clock.flush()
    assert [FrameWindows.frame_stamp(w) for w in windows] == FRAME_STAMPS.tolist()
    for w, prev in zip(windows, [0, *FRAME_STAMPS[:-1]], strict=True):
        want = t[(t > prev) & (t <= FrameWindows.frame_stamp(w))]
        np.testing.assert_array_equal(w.events.t, want)


def test_frame_windows_reset_reopens_at_the_first_frame_not_yet_emitted():
    """Frames registered before the reset but not emitted are not lost: the first reopens the stream."""
    t = frame_stream()
    clock = FrameWindows(FRAME_STAMPS)
    before = clock.push(batch(t[t < 3_500_000]))  # frames 1-3 emitted; frame 4 registered, still open
    assert [FrameWindows.frame_stamp(w) for w in before] == FRAME_STAMPS[:3].tolist()
    clock.reset()
    after = clock.push(batch(t[t >= 3_600_000])) + clock.flush()
    # frame 4 only reopens the stream (its events before the reset are gone); frames 5-10 all follow
    assert [FrameWindows.frame_stamp(w) for w in after] == FRAME_STAMPS[4:].tolist()
    first = after[0].events.t
    assert first.min() > FRAME_STAMPS[3] and first.max() <= FRAME_STAMPS[4]

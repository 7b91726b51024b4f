"""The standstill hold stage: quiet windows repeat the last depth and keep the recurrent state."""

from __future__ import annotations

import numpy as np
import pytest

from e2depth_ros.errors import ConfigError
from e2depth_ros.model import DepthEstimator, load_checkpoint
from e2depth_ros.pipeline import DepthPipeline
from e2depth_ros.standstill_hold import Activity, HoldConfig, StandstillHold, window_activity
from e2depth_ros.types import EventBatch, Window

MS = 1_000_000
T0 = 1_000_000_000


def _batch(x, y, t, width: int = 64, height: int = 48) -> EventBatch:
    n = len(x)
    p = np.where(np.arange(n) % 2 == 0, 1, -1).astype(np.int8)
    return EventBatch(np.asarray(x, np.uint16), np.asarray(y, np.uint16), np.asarray(t, np.int64), p, width, height)


def _noise(t0: int, duration_ns: int) -> EventBatch:
    """Isolated events on a 4 px lattice: no event has a neighbour, as sensor noise mostly has not."""
    ys, xs = np.mgrid[0:48:4, 0:64:4]
    t = t0 + np.linspace(0, duration_ns - 1, xs.size).astype(np.int64)
    return _batch(xs.ravel(), ys.ravel(), t)


def _window(batch: EventBatch, index: int, t0: int, duration_ns: int = 50 * MS) -> Window:
    return Window(index, t0, t0 + duration_ns, batch)


def test_activity_counts_events_with_a_neighbour_per_pixel_and_second_and_their_share():
    line = _batch(np.arange(10, 20), np.full(10, 5), T0 + np.arange(10))  # 10 adjacent pixels
    assert window_activity(_window(line, 0, T0), 64, 48) == Activity(pytest.approx(10 / (64 * 48) / 0.05), 1.0)
    assert window_activity(_window(line, 0, T0, 100 * MS), 64, 48).rate == pytest.approx(10 / (64 * 48) / 0.1)
    noise = _noise(T0, 50 * MS)
    assert window_activity(_window(noise, 0, T0), 64, 48) == Activity(0.0, 0.0)
    both = _batch([*noise.x, *line.x], [*noise.y, *line.y], T0 + np.arange(len(noise) + 10))
    assert window_activity(_window(both, 0, T0), 64, 48).fraction == pytest.approx(
        (10 + 3) / (len(noise) + 10)  # the line's 10 and the 3 lattice events on row 4 next to it
    )
    corner = _batch([0, 63, 63], [0, 47, 46], T0 + np.arange(3))  # borders: no wrap-around neighbours
    assert window_activity(_window(corner, 0, T0), 64, 48) == Activity(pytest.approx(2 / (64 * 48) / 0.05), 2 / 3)
    assert window_activity(_window(_batch([], [], []), 0, T0), 64, 48) == Activity(0.0, 0.0)


class _Rates(StandstillHold):
    """The stage's decision rule driven by given activities (the activity itself is tested above)."""

    def run(self, rates: list[float], fraction: float = 0.3) -> list[bool]:
        return [self.quiet(Activity(rate, fraction), 50 * MS) for rate in rates]


def test_a_drop_below_the_ratio_of_recent_motion_holds_until_motion_returns():
    hold = _Rates(HoldConfig(ratio=0.25, history=10, min_history=5))
    assert hold.run([0.01] * 4) == [False] * 4  # no reference yet: always step
    assert hold.run([1.0] * 6) == [False] * 6  # median of the last 10 stepped levels: 1.0 after these
    assert hold.run([0.2, 0.1, 0.24]) == [True] * 3
    assert hold.run([0.3, 0.2]) == [False, True]  # 0.3 steps (its level joins: median still 1.0), 0.2 holds
    hold.reset()
    assert hold.run([0.0] * 5) == [False] * 5  # after a reset the reference is measured afresh


def test_a_drop_of_structured_events_that_stay_edges_steps_and_resets_the_level():
    hold = _Rates(HoldConfig(ratio=0.25, max_fraction=0.6, deep_ratio=0.05, history=5, min_history=5))
    assert hold.run([10.0] * 5) == [False] * 5
    assert hold.run([1.0] * 3, fraction=0.9) == [False] * 3  # a plain stretch of road: still edges
    assert hold.run([1.0, 1.0]) == [False, False]  # median of 10, 10, 1, 1, 1 is 1 now: not a drop
    assert hold.run([0.2]) == [True]


def test_a_deep_drop_holds_even_when_the_events_left_are_edges():
    # a sensor without noise: in a stop only a passing car sends events, every one with a neighbour
    hold = _Rates(HoldConfig(ratio=0.35, max_fraction=0.7, deep_ratio=0.1, history=10, min_history=5))
    assert hold.run([2.0] * 5) == [False] * 5
    assert hold.run([0.15, 0.05, 0.0], fraction=1.0) == [True] * 3  # below 0.1 x 2.0: quiet
    assert hold.run([0.3], fraction=1.0) == [False]  # 0.15 of the level with edges: a plain stretch, steps
    off = _Rates(HoldConfig(ratio=0.35, max_fraction=0.7, deep_ratio=0.0, history=10, min_history=5))
    assert off.run([2.0] * 5 + [0.05, 0.05], fraction=1.0) == [False] * 7  # without it, edges always step


def test_a_slow_decline_keeps_stepping_and_a_hold_ends_after_max_hold_s():
    crawl = _Rates(HoldConfig(ratio=0.25, history=10, min_history=5))
    assert not any(crawl.run([float(0.9**k) for k in range(60)]))  # decelerating by 10 % per window
    long = _Rates(HoldConfig(ratio=0.5, history=10, min_history=5, max_hold_s=0.1))
    assert long.run([1.0] * 5 + [0.1] * 4) == [False] * 5 + [True, True, False, False]


def test_bad_hold_settings_are_refused():
    for kwargs, match in (
        ({"ratio": 0.0}, "ratio"),
        ({"ratio": 1.5}, "ratio"),
        ({"min_history": 0}, "min_history"),
        ({"history": 3, "min_history": 5}, "min_history"),
        ({"max_hold_s": 0.0}, "max_hold_s"),
        ({"max_fraction": 0.0}, "max_fraction"),
        ({"deep_ratio": -0.1}, "deep_ratio"),
        ({"ratio": 0.2, "deep_ratio": 0.3}, "deep_ratio"),
    ):
        with pytest.raises(ConfigError, match=match):
            HoldConfig(**kwargs)


@pytest.fixture
def model(tiny_checkpoint):
    return load_checkpoint(tiny_checkpoint).model


def _frames(pipeline: DepthPipeline, batches: list[EventBatch]) -> list:
    return [pipeline.infer(w) for b in batches for w in pipeline.ingest_batch(b)]


def test_quiet_windows_repeat_the_depth_and_motion_resumes_from_the_kept_state(model, scene):
    moving = scene.moving_bar(T0, 300 * MS)
    quiet_start = T0 + 300 * MS
    resumed = scene.moving_bar(quiet_start + 150 * MS, 150 * MS)
    held = DepthPipeline(DepthEstimator(model), hold=HoldConfig(ratio=0.25, history=10, min_history=3))
    a = _frames(held, [moving, _noise(quiet_start, 150 * MS), resumed])
    a += _frames(held, [_noise(T0 + 600 * MS, MS)])  # closes the last moving window
    assert [f.extras["held"] for f in a] == [False] * 6 + [True] * 3 + [False] * 3
    for f in a[6:9]:
        np.testing.assert_array_equal(f.depth_m, a[5].depth_m)
        np.testing.assert_array_equal(f.log_depth, a[5].log_depth)
    assert held.counters().windows_held == 3 and held.counters().windows_inferred == 12
    # the network never saw the quiet windows: motion goes on as if they had been dropped
    plain = DepthPipeline(DepthEstimator(model))
    windows = [w for bb in (moving, _noise(quiet_start, 150 * MS), resumed, _noise(T0 + 600 * MS, MS))
               for w in plain.ingest_batch(bb)]  # fmt: skip
    for k, w in enumerate(windows):
        if k in (6, 7, 8):
            plain.drop(w)
        else:
            np.testing.assert_array_equal(plain.infer(w).depth_m, a[k].depth_m)
    without = _frames(DepthPipeline(DepthEstimator(model)), [moving, _noise(quiet_start, 150 * MS), resumed])
    assert not np.array_equal(without[6].depth_m, a[6].depth_m)  # stepping on noise would have changed it


def test_a_reset_is_never_held_over(model, scene):
    pipeline = DepthPipeline(DepthEstimator(model), hold=HoldConfig(ratio=0.25, history=10, min_history=3))
    _frames(pipeline, [scene.moving_bar(T0, 300 * MS)])
    pipeline.request_reset()
    frames = _frames(pipeline, [_noise(T0 + 400 * MS, 200 * MS)])
    assert frames and not any(f.extras["held"] for f in frames)  # no reference after the reset: steps
    assert pipeline.counters().windows_held == 0

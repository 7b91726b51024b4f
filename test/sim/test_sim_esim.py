"""ESIM event model on hand-made log-intensity frames with known crossings."""

from __future__ import annotations

import numpy as np
import pytest

from e2depth_ros.errors import ConfigError
from e2depth_ros.sim.esim import EventModelConfig, EventSimulator

US = 1000


def _sim(frame: np.ndarray, **cfg) -> EventSimulator:
    return EventSimulator(EventModelConfig(**{"sigma": 0.0, **cfg}), frame, 0, np.random.default_rng(0))


def test_ramp_emits_one_event_per_threshold_crossing_at_interpolated_times() -> None:
    sim = _sim(np.zeros((1, 1)), c_pos=0.25, c_neg=0.4)
    x, y, t, p = sim.step(np.ones((1, 1)), 1000 * US)
    np.testing.assert_array_equal(t, [250 * US, 500 * US, 750 * US, 1000 * US])
    assert (p == 1).all() and x.dtype == np.uint16 and y.dtype == np.uint16 and t.dtype == np.int64
    x, y, t, p = sim.step(np.full((1, 1), 1.0 - 0.8), 2000 * US)  # down by 0.8 = two C- of 0.4
    np.testing.assert_array_equal(t, [1500 * US, 2000 * US])
    np.testing.assert_array_equal(p, [-1, -1])
    assert p.dtype == np.int8


def test_sub_threshold_change_accumulates_against_the_reference() -> None:
    sim = _sim(np.zeros((1, 1)), c_pos=0.25)
    assert sim.step(np.full((1, 1), 0.15), 1000 * US)[2].size == 0
    t = sim.step(np.full((1, 1), 0.3), 2000 * US)[2]
    np.testing.assert_array_equal(t, [1667 * US])  # crossing 0.25 between 0.15 and 0.3, on the 1 us grid


def test_refractory_period_drops_events_too_close_to_the_previous_one() -> None:
    sim = _sim(np.zeros((1, 1)), c_pos=0.25, refractory_ns=400 * US)
    t = sim.step(np.ones((1, 1)), 1000 * US)[2]
    np.testing.assert_array_equal(t, [250 * US, 750 * US])
    t = sim.step(np.full((1, 1), 1.25), 1100 * US)[2]  # 350 us after the last kept event: dropped
    assert t.size == 0


def test_static_frames_without_noise_give_no_events_and_leak_gives_on_events() -> None:
    frame = np.random.default_rng(1).normal(size=(10, 10))
    quiet = _sim(frame)
    assert sum(quiet.step(frame, (k + 1) * 10_000 * US)[2].size for k in range(20)) == 0
    leaky = _sim(frame, c_pos=0.2, leak_hz=10.0)
    p = np.concatenate([leaky.step(frame, (k + 1) * 10_000 * US)[3] for k in range(100)])  # 1 s
    assert (p == 1).all()
    assert 900 <= p.size <= 1000  # 10 Hz per pixel, 100 pixels, first event after 0.1 s


def test_shot_noise_rate_and_ordering() -> None:
    frame = np.zeros((20, 30))
    sim = _sim(frame, shot_noise_hz=5.0)
    out = [sim.step(frame, (k + 1) * 50_000 * US) for k in range(20)]  # 1 s
    t = np.concatenate([o[2] for o in out])
    p = np.concatenate([o[3] for o in out])
    expected = 5.0 * frame.size
    assert abs(t.size - expected) < 5 * np.sqrt(expected)
    assert (np.diff(t) >= 0).all() and set(np.unique(p)) == {-1, 1}
    assert (t % US == 0).all() and t.min() > 0 and t.max() <= 1000_000 * US


def test_moving_edge_fires_only_where_the_edge_passes() -> None:
    cols = np.arange(40)
    frames = [np.where(cols[None, :] < 10 + k, np.log(0.8), np.log(0.1)).repeat(5, 0) for k in range(6)]
    sim = _sim(frames[0], c_pos=0.3, c_neg=0.3)
    xs = np.concatenate([sim.step(f, (k + 1) * 1000 * US)[0] for k, f in enumerate(frames[1:])])
    assert xs.size == 5 * 5 * int(np.log(0.8 / 0.1) // 0.3)
    assert set(np.unique(xs)) == set(range(10, 15))


def test_threshold_mismatch_and_bad_parameters() -> None:
    sim = EventSimulator(EventModelConfig(c_pos=0.3, sigma=0.03), np.zeros((100, 100)), 0, np.random.default_rng(0))
    assert sim.c_pos.std() == pytest.approx(0.03, rel=0.05)
    with pytest.raises(ConfigError, match="c_pos"):
        EventModelConfig(c_pos=0.0)
    with pytest.raises(ConfigError, match="leak_hz"):
        EventModelConfig(leak_hz=-1.0)
    with pytest.raises(ValueError, match="multiples of 1000 ns"):
        sim.step(np.zeros((100, 100)), 1500)

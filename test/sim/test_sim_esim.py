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


def test_hot_pixels_fire_at_their_rate_on_a_static_scene_and_nowhere_else() -> None:
    frame = np.zeros((20, 50))
    sim = _sim(frame, hot_pixel_fraction=0.004, hot_pixel_hz=100.0)
    steps = [sim.step(frame, (k + 1) * 10_000 * US) for k in range(100)]
    x, y, t, p = (np.concatenate(a) for a in zip(*steps, strict=True))
    pixels = set(zip(x.tolist(), y.tolist(), strict=True))
    assert len(pixels) == 4  # 0.4 % of 1000 pixels
    assert 300 < t.size < 500  # 4 pixels x 100 Hz x 1 s
    assert set(np.unique(p).tolist()) == {-1, 1}


def test_threshold_drift_modulates_the_event_rate_over_its_period() -> None:
    ramp = np.linspace(0.0, 4.0, 401)  # log intensity rises 1 per second for one 4 s drift period
    rates = {}
    for name, drift in (("still", 0.0), ("drift", 0.3)):
        sim = _sim(np.zeros((1, 1)), c_pos=0.02, threshold_drift=drift, drift_period_s=4.0)
        t = np.concatenate([sim.step(np.full((1, 1), v), k * 10_000 * US)[2] for k, v in enumerate(ramp[1:], 1)])
        rates[name] = np.bincount(t // (1000 * 1000 * US), minlength=4)[:4]  # events per second
    assert rates["still"].max() - rates["still"].min() <= 1 and rates["still"].sum() in (199, 200)
    assert rates["drift"].max() / rates["drift"].min() > 1.3  # 1/(1 + 0.3 sin): up to 1.86 between quarters


def test_refractory_spread_gives_pixels_different_refractory_periods() -> None:
    sim = _sim(np.zeros((10, 10)), refractory_ns=400 * US, refractory_spread=0.5)
    assert sim.refractory.std() > 50 * US and abs(np.median(sim.refractory) - 400 * US) < 100 * US
    with pytest.raises(ConfigError, match="hot_pixel_fraction"):
        EventModelConfig(hot_pixel_fraction=0.5)
    with pytest.raises(ConfigError, match="threshold_drift"):
        EventModelConfig(threshold_drift=0.7)

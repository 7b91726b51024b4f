"""Event statistics of whole simulated sequences (tiny images, fractions of a second)."""

from __future__ import annotations

import numpy as np
import pytest

from e2depth_ros.sim.esim import log_intensity
from e2depth_ros.sim.generate import SequenceSpec, build_world, image_motion, simulate_sequence
from e2depth_ros.sim.render import Renderer
from e2depth_ros.sim.scene import SceneConfig

STILL_WORLD = SceneConfig(moving_cars=0, people=False, texture_size=128)


def _spec(speed: float, **kw) -> SequenceSpec:
    base = {
        "index": 0,
        "seed": 7,
        "seconds": 0.4,
        "width": 64,
        "height": 48,
        "speed_range": (speed, speed),
        "stops": False,
        "scene": STILL_WORLD,
        "contrast": (0.2, 0.2),
        "noise": False,
    }
    return SequenceSpec(**{**base, **kw})


@pytest.fixture(scope="module")
def fast() -> tuple:
    spec = _spec(12.0)
    return spec, simulate_sequence(spec)


def test_static_scene_without_noise_gives_no_events() -> None:
    sim = simulate_sequence(_spec(0.0, seconds=0.2))
    assert len(sim.events) == 0
    assert sim.depth_m.shape == (5, 48, 64)
    np.testing.assert_array_equal(sim.depth_m[0], sim.depth_m[-1])  # nothing moved


def test_polarity_is_roughly_balanced_under_forward_motion(fast) -> None:
    _, sim = fast
    on = float((sim.events.p == 1).mean())
    assert len(sim.events) > 1000
    assert 0.3 < on < 0.7


def test_event_rate_grows_with_speed(fast) -> None:
    _, sim_fast = fast
    slow = simulate_sequence(_spec(3.0))
    assert len(sim_fast.events) > 1.5 * len(slow.events) > 0


def test_events_concentrate_on_edges_and_texture(fast) -> None:
    spec, sim = fast
    scene, cam, traj, ev_cfg, _ = build_world(spec)
    renderer = Renderer(scene, cam)
    pos, rot = traj.pose(0.2)
    logi = log_intensity(renderer.intensity(pos, rot, 0.2), ev_cfg.log_eps)
    grad = np.hypot(*np.gradient(logi))
    t_mid = sim.meta["t0_ns"] + 200_000_000
    near = np.abs(sim.events.t - t_mid) < 25_000_000
    counts = np.bincount(sim.events.y[near].astype(np.int64) * 64 + sim.events.x[near], minlength=64 * 48)
    busy = counts.reshape(48, 64) > 0
    assert grad[busy].mean() > 2.0 * grad[~busy].mean()
    top = np.sort(counts)[::-1]
    assert top[: counts.size // 10].sum() > 0.4 * counts.sum()  # 10 % of pixels carry > 40 % of events


def test_events_are_sorted_on_the_microsecond_grid_and_inside_the_sequence(fast) -> None:
    _, sim = fast
    t = sim.events.t
    assert (np.diff(t) >= 0).all() and (t % 1000 == 0).all()
    assert t[0] > sim.stamps_ns[0] and t[-1] <= sim.stamps_ns[-1]
    np.testing.assert_array_equal(np.diff(sim.stamps_ns), 50_000_000)
    assert sim.events.x.max() < 64 and sim.events.y.max() < 48


def test_render_rate_adapts_to_image_motion(fast) -> None:
    spec = fast[0]
    scene, cam, traj, _, _ = build_world(spec)
    probe = Renderer(scene, cam)
    assert image_motion(scene, cam, traj, 0.1, 0.15, probe) > image_motion(scene, cam, traj, 0.1, 0.11, probe)
    dense = simulate_sequence(_spec(12.0, seconds=0.2, max_px_per_step=0.1, max_substeps=500))
    assert dense.meta["renders"] > 1 + 4 * spec.min_substeps

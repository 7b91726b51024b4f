"""Procedural world and trajectory invariants: speeds, stops, rotation rates, free driving lane."""

from __future__ import annotations

import math

import numpy as np
import pytest

from e2depth_ros.errors import ConfigError
from e2depth_ros.sim.scene import SceneConfig, make_scene, make_trajectory


def _yaw(rot: np.ndarray) -> float:
    return math.atan2(rot[0, 2], rot[2, 2])


def test_speed_profile_stays_in_range_and_includes_stops() -> None:
    traj = make_trajectory(np.random.default_rng(4), 30.0, (3.0, 15.0), stops=True)
    t = np.arange(0.0, 30.0, 0.05)
    speed = np.array([traj.speed(x) for x in t])
    assert speed.min() >= -1e-6 and speed.max() <= 15.0 + 1e-6
    assert (speed < 0.01).mean() > 0.05  # stopped for a while
    stopped = t[speed < 1e-4]
    a, b = traj.pose(stopped[0]), traj.pose(stopped[0] + 0.04)
    np.testing.assert_allclose(a[0], b[0], atol=1e-6)
    np.testing.assert_allclose(a[1], b[1], atol=1e-9)  # no rotation while stopped
    no_stop = make_trajectory(np.random.default_rng(4), 30.0, (3.0, 15.0), stops=False)
    assert min(no_stop.speed(x) for x in t[20:]) > 2.5


def test_rotation_rates_are_moderate_and_rotations_can_be_disabled() -> None:
    traj = make_trajectory(np.random.default_rng(5), 10.0, (15.0, 15.0), stops=False)
    yaws = np.unwrap([_yaw(traj.pose(x)[1]) for x in np.arange(0.0, 10.0, 0.01)])
    rate = np.degrees(np.abs(np.diff(yaws)) / 0.01)
    assert 0.5 < rate.max() < 25.0
    flat = make_trajectory(np.random.default_rng(5), 2.0, (10.0, 10.0), stops=False, rotations=False)
    pos, rot = flat.pose(1.5)
    np.testing.assert_allclose(rot, np.eye(3), atol=1e-12)
    assert pos[2] == pytest.approx(flat.arc_length(1.5)) and pos[1] == 0.0


def test_camera_path_never_enters_a_box() -> None:
    for seed in range(4):
        rng = np.random.default_rng(seed)
        scene = make_scene(rng, SceneConfig(length_m=200.0, texture_size=64))
        traj = make_trajectory(rng, 12.0, (10.0, 15.0), road_half_width=scene.road_half_width)
        for t in np.arange(0.0, 12.0, 0.1):
            pos, _ = traj.pose(t)
            bmin, bmax = scene.boxes_at(t)
            inside = ((pos > bmin - 0.3) & (pos < bmax + 0.3)).all(axis=1)
            assert not inside.any(), (seed, t)


def test_scene_contents_and_bad_input() -> None:
    scene = make_scene(np.random.default_rng(0), SceneConfig(length_m=150.0, texture_size=64, lighting="night"))
    assert scene.lighting == "night" and scene.gain < 0.1 and scene.shot_noise_hz >= 0.3
    assert (scene.box_max > scene.box_min).all()
    np.testing.assert_allclose(scene.box_max[:, 1], scene.ground_y)  # everything stands on the ground
    moving = np.abs(scene.box_vel[:, 2]) > 0
    assert moving.sum() == 3 and (np.abs(scene.box_vel[moving, 2]) >= 3.0).all()
    with pytest.raises(ConfigError, match="speed range"):
        make_trajectory(np.random.default_rng(0), 1.0, (5.0, 2.0))

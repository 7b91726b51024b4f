"""Procedural world and trajectory invariants: speeds, stops, rotation rates, free driving lane."""

from __future__ import annotations

import math

import numpy as np
import pytest

from e2depth_ros.errors import ConfigError
from e2depth_ros.sim.scene import LAYOUTS, SceneConfig, make_scene, make_trajectory
from e2depth_ros.sim.textures import MATERIALS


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


@pytest.mark.parametrize("layout", ["street", *LAYOUTS])
def test_camera_path_never_enters_a_box(layout: str) -> None:
    for seed in range(4):
        rng = np.random.default_rng(seed)
        scene = make_scene(rng, SceneConfig(length_m=200.0, texture_size=64, layout=layout, camera_height_m=(1.0, 2.4)))
        assert scene.layout == layout
        traj = make_trajectory(
            rng, 12.0, (10.0, 15.0), road_half_width=scene.road_half_width, yaw_deg=9.0, pitch_bias_deg=4.0
        )
        for t in np.arange(0.0, 12.0, 0.1):
            pos, _ = traj.pose(t)
            bmin, bmax = scene.boxes_at(t)
            inside = ((pos > bmin - 0.3) & (pos < bmax + 0.3)).all(axis=1)
            assert not inside.any(), (seed, t)


def test_scene_contents_and_bad_input() -> None:
    scene = make_scene(np.random.default_rng(0), SceneConfig(length_m=150.0, texture_size=64, lighting="night"))
    assert scene.lighting == "night" and scene.gain < 0.1 and scene.shot_noise_hz >= 0.3
    assert (scene.box_max > scene.box_min).all()
    grounded = scene.box_material != MATERIALS["foliage"]  # tree canopies float above their trunks
    np.testing.assert_allclose(scene.box_max[grounded, 1], scene.ground_y)  # everything else stands on the ground
    assert (scene.box_max[~grounded, 1] < scene.ground_y - 1.5).all()
    moving = (np.abs(scene.box_vel[:, 2]) > 0) & (scene.box_material == MATERIALS["car"])
    assert moving.sum() == 3 and (np.abs(scene.box_vel[moving, 2]) >= 3.0).all()
    with pytest.raises(ConfigError, match="speed range"):
        make_trajectory(np.random.default_rng(0), 1.0, (5.0, 2.0))


def test_layouts_differ_in_what_they_put_beside_the_road() -> None:
    def scene(layout: str, seed: int = 1):
        return make_scene(np.random.default_rng(seed), SceneConfig(length_m=150.0, texture_size=64, layout=layout))

    alley, avenue, open_ = scene("alley"), scene("avenue"), scene("open")
    assert alley.road_half_width < 4.0 < 8.0 <= avenue.road_half_width
    facades = [MATERIALS[m] for m in ("facade_windows", "facade_brick", "facade_panels")]

    def nearest_facade(s) -> float:
        sel = np.isin(s.box_material, facades)
        return float(np.minimum(np.abs(s.box_min[sel, 0]), np.abs(s.box_max[sel, 0])).min()) if sel.any() else np.inf

    assert nearest_facade(alley) < 6.0 and nearest_facade(open_) > 25.0
    people = scene("street", 3).box_material == MATERIALS["person"]
    speeds = np.abs(scene("street", 3).box_vel[people, 2])
    assert people.any() and (speeds >= 0.8).all() and (speeds <= 7.0).all()
    with pytest.raises(ConfigError, match="layout"):
        SceneConfig(layout="desert")
    with pytest.raises(ConfigError, match="camera height"):
        SceneConfig(camera_height_m=(2.0, 1.0))


def test_pitch_bias_tilts_the_camera_for_the_whole_sequence() -> None:
    traj = make_trajectory(np.random.default_rng(2), 2.0, (5.0, 5.0), stops=False, rotations=False, pitch_bias_deg=3.0)
    for t in (0.0, 1.0):
        rot = traj.pose(t)[1]
        assert math.degrees(math.atan2(rot[2, 1], rot[1, 1])) == pytest.approx(3.0)

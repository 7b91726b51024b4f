"""Procedural world and trajectory invariants: speeds, stops, rotation rates, free driving lane."""

from __future__ import annotations

import math

import numpy as np
import pytest

from e2depth_ros.errors import ConfigError
from e2depth_ros.sim.cli import build_parser
from e2depth_ros.sim.generate import SequenceSpec, build_world
from e2depth_ros.sim.render import Renderer
from e2depth_ros.sim.scene import LAYOUTS, SceneConfig, camera_from_hfov, make_scene, make_trajectory, right_turn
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


@pytest.mark.parametrize("layout", ["street", *(name for name in LAYOUTS if name != "highway")])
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


def _wide_world(index: int, layout: str = "random", seconds: float = 8.0):
    spec = SequenceSpec(
        index=index,
        seed=11,
        seconds=seconds,
        width=64,
        height=48,
        variety=2,
        scene=SceneConfig(texture_size=64, layout=layout, camera_height_m=(1.0, 2.4), variety=2),
    )
    scene, _, traj, _, _ = build_world(spec)
    return scene, traj


@pytest.mark.parametrize("layout", ["street", "alley", "avenue", "highway"])
def test_wide_worlds_keep_the_camera_on_asphalt_and_clear_of_every_box(layout: str) -> None:
    turns = 0
    for index in range(6):
        scene, traj = _wide_world(index, layout)
        assert scene.layout == layout and (scene.cross_z.size > 0) == (layout != "highway")
        turns += math.isfinite(traj.turn_s)
        t = np.arange(0.0, 8.0, 0.05)
        pos = np.array([traj.pose(x)[0] for x in t])
        assert scene.on_road(pos[:, 0], pos[:, 2]).all()
        for x, p in zip(t, pos, strict=True):
            lo, hi = scene.boxes_at(x)
            assert not ((p > lo - 0.3) & (p < hi + 0.3)).all(axis=1).any(), (index, x)
    assert (turns > 0) == (layout != "highway")


def test_a_cross_street_opens_the_view_down_it_and_is_paved() -> None:
    scene = make_scene(
        np.random.default_rng(3), SceneConfig(length_m=200.0, texture_size=64, layout="street", variety=2)
    )
    zc, w = float(scene.cross_z[0]), float(scene.cross_half_width[0])
    assert scene.on_road(np.array([scene.road_half_width + 30.0]), np.array([zc]))[0]
    facades = np.isin(scene.box_material, [MATERIALS[m] for m in ("facade_windows", "facade_brick", "facade_panels")])
    assert not ((scene.box_min[facades, 2] < zc + w) & (scene.box_max[facades, 2] > zc - w)).any()
    down_the_side = facades & (scene.box_min[:, 0] > scene.road_half_width + scene.sidewalk + 20.0)
    assert (np.abs(0.5 * (scene.box_min[down_the_side, 2] + scene.box_max[down_the_side, 2]) - zc) < w + 30.0).any()
    cam = camera_from_hfov(32, 24, 60.0)
    right = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # optical axis along +X
    renderer = Renderer(scene, cam)
    look = lambda z: float(np.nan_to_num(renderer.depth(np.array([2.0, 0.0, z]), right, 0.0), nan=80.0)[12, 16])  # noqa: E731
    assert look(zc) > 40.0  # down the side street
    assert min(look(z) for z in zc + np.array([-w - 12.0, w + 12.0, w + 20.0])) < 30.0  # a building on the block


def test_a_right_turn_ends_in_the_side_street_heading_along_it() -> None:
    scene = make_scene(
        np.random.default_rng(5), SceneConfig(length_m=200.0, texture_size=64, layout="street", variety=2)
    )
    straight = make_trajectory(
        np.random.default_rng(1), 10.0, (8.0, 8.0), stops=False, road_half_width=scene.road_half_width
    )
    traj = right_turn(np.random.default_rng(2), straight, scene, 10.0)
    assert math.isfinite(traj.turn_s) and traj.turn_radius > 1.5
    zc, w = min(zip(scene.cross_z, scene.cross_half_width, strict=True))
    t = np.arange(0.0, 10.0, 0.01)
    poses = [traj.pose(x) for x in t]
    pos = np.array([p for p, _ in poses])
    assert np.linalg.norm(np.diff(pos, axis=0), axis=1).max() < 8.0 * 0.01 * 1.5  # continuous at the arc's ends
    yaw = np.degrees(np.unwrap([_yaw(r) for _, r in poses]))
    assert abs(yaw[0]) < 10.0 and abs(yaw[-1] - 90.0) < 10.0
    assert abs(pos[-1, 2] - zc) < w and pos[-1, 0] > scene.road_half_width + scene.sidewalk + 20.0
    np.testing.assert_allclose(straight.pose(0.5)[0], traj.pose(0.5)[0])  # the same drive before the turn


def test_highway_is_fast_without_stops_and_its_traffic_keeps_out_of_the_ego_lane() -> None:
    scene, traj = _wide_world(4, "highway")
    speed = np.array([traj.speed(x) for x in np.arange(0.01, 8.0, 0.1)])
    assert speed.min() >= 15.0 - 1e-6 and speed.max() <= 30.0 + 1e-6
    moving = np.abs(scene.box_vel[:, 2]) > 0
    assert moving.any() and (np.abs(scene.box_vel[moving, 2]) >= 15.0).all()
    centre = 0.5 * (scene.box_min[moving, 0] + scene.box_max[moving, 0])
    assert (np.abs(centre - traj.lane_x) > 3.0).all()
    with pytest.raises(ConfigError, match="highway needs variety 2"):
        SceneConfig(layout="highway")


def test_slow_driving_crawls_and_stops_for_long() -> None:
    traj = make_trajectory(np.random.default_rng(8), 120.0, (3.0, 15.0), stops=True, slow=True)
    t = np.arange(0.0, 120.0, 0.05)
    speed = np.array([traj.speed(x) for x in t])
    assert ((speed > 0.4) & (speed < 3.0)).mean() > 0.05
    stopped = np.flatnonzero(speed < 1e-3)
    runs = np.split(stopped, np.flatnonzero(np.diff(stopped) > 1) + 1)
    assert max(len(r) for r in runs) * 0.05 > 4.0


def test_variety_levels_on_the_command_line_and_in_specs(tmp_path) -> None:
    parse = lambda *a: build_parser().parse_args(["--out", str(tmp_path), *a]).variety  # noqa: E731
    assert (parse(), parse("--variety"), parse("--variety", "2")) == (0, 1, 2)
    with pytest.raises(SystemExit):
        parse("--variety", "3")
    with pytest.raises(ConfigError, match="variety"):
        SequenceSpec(index=0, seed=0, seconds=1.0, variety=3)


def test_contrast_is_drawn_from_the_requested_range_and_the_default_keeps_old_draws(tmp_path) -> None:
    from e2depth_ros.sim.cli import _specs

    def contrasts(**kw) -> list[tuple[float, float]]:
        out = []
        for index in range(6):
            events = build_world(SequenceSpec(index=index, seed=7, seconds=1.0, **kw))[3]
            out.append((events.c_pos, events.c_neg))
        return out

    default = contrasts()
    assert default == contrasts(contrast_range=(0.15, 0.45)), "the default range is U(0.15, 0.45)"
    assert all(0.15 <= c <= 0.45 for c, _ in default)
    low = contrasts(contrast_range=(0.05, 0.1))
    assert all(0.05 <= c <= 0.1 and 0.8 * c <= n <= 1.25 * c for c, n in low)
    assert contrasts(contrast=(0.3, 0.2)) == [(0.3, 0.2)] * 6
    for bad in ((0.0, 0.3), (0.4, 0.2)):
        with pytest.raises(ConfigError, match="contrast_range"):
            SequenceSpec(index=0, seed=0, seconds=1.0, contrast_range=bad)
    args = build_parser().parse_args(["--out", str(tmp_path), "--sequences", "2", "--contrast-range", "0.08", "0.6"])
    assert {s.contrast_range for s in _specs(args)} == {(0.08, 0.6)}

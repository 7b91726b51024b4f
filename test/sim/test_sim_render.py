"""Ray caster geometry and texture prefiltering against closed-form answers."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from e2depth_ros.errors import ConfigError
from e2depth_ros.sim.render import GROUND, MAX_DEPTH_M, SKY, Renderer
from e2depth_ros.sim.scene import Camera, SceneConfig, camera_from_hfov, make_scene
from e2depth_ros.sim.textures import make_texture_bank

EMPTY = SceneConfig(
    buildings=False, parked_cars_per_100m=0, moving_cars=0, poles_per_100m=0, trees=False, people=False, texture_size=64
)
CAM = Camera(64, 48, 50.0, 50.0, 31.5, 23.5)


def _scene(**boxes):
    scene = make_scene(np.random.default_rng(3), EMPTY)
    return dataclasses.replace(scene, **boxes) if boxes else scene


def test_ground_plane_depth_matches_analytic_rows() -> None:
    scene = _scene()
    r = Renderer(scene, CAM)
    depth = r.depth(np.zeros(3), np.eye(3), 0.0)
    v = np.arange(CAM.height)
    below = v > CAM.cy
    expected = scene.ground_y * CAM.fy / (v[below] - CAM.cy)
    expected = np.minimum(expected, MAX_DEPTH_M)
    np.testing.assert_allclose(depth[below], np.repeat(expected[:, None], CAM.width, 1), rtol=1e-5)
    assert np.isnan(depth[~below]).all()  # sky above the horizon


def test_far_ground_is_clipped_not_nan() -> None:
    scene = _scene()
    cam = Camera(64, 48, 50.0, 50.0, 31.5, 23.9)  # row 24 sees the ground at h * f / 0.1 > 600 m
    depth = Renderer(scene, cam).depth(np.zeros(3), np.eye(3), 0.0)
    assert depth[24, 0] == pytest.approx(MAX_DEPTH_M)


def test_box_face_depth_is_optical_z_and_moves_with_velocity() -> None:
    scene = _scene(
        box_min=np.array([[-2.0, -2.0, 10.0]]),
        box_max=np.array([[2.0, 1.0, 12.0]]),
        box_vel=np.array([[0.0, 0.0, 5.0]]),
        box_material=np.array([2]),
        box_gain=np.ones(1),
    )
    r = Renderer(scene, CAM)
    hits = r.cast(np.zeros(3), np.eye(3), 0.0)
    centre = hits.obj == 0
    assert centre[24, 32] and hits.axis[24, 32] == 2
    np.testing.assert_allclose(hits.t[centre], 10.0, rtol=1e-6)  # a fronto-parallel face: Z constant
    later = r.depth(np.zeros(3), np.eye(3), 1.0)
    assert later[24, 32] == pytest.approx(15.0, rel=1e-6)
    assert (hits.obj[hits.obj != 0] != 0).all() and GROUND in hits.obj and SKY in hits.obj


def test_rotated_camera_keeps_optical_z_depth() -> None:
    scene = _scene()
    pitch = np.radians(10.0)
    rot = np.array([[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)], [0, np.sin(pitch), np.cos(pitch)]])
    depth = Renderer(scene, CAM).depth(np.zeros(3), rot, 0.0)
    v, u = 40, 10
    ray = rot @ np.array([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, 1.0])
    assert depth[v, u] == pytest.approx(scene.ground_y / ray[1], rel=1e-5)


def test_mip_lookup_converges_to_texture_mean_for_large_footprints() -> None:
    bank = make_texture_bank(np.random.default_rng(0), 64)
    mats = np.zeros(200, np.int64)
    u = np.linspace(0.0, 50.0, 200, dtype=np.float32)
    coarse = bank.sample(mats, u, u * 0.7, np.full(200, 1e4, np.float32))
    level0 = bank.flat[bank.offsets[0, 0] : bank.offsets[0, 1]]
    np.testing.assert_allclose(coarse, level0.mean(), rtol=1e-4)
    fine = bank.sample(mats, u, u * 0.7, np.full(200, 1e-3, np.float32))
    assert fine.std() > 10 * coarse.std()


def test_supersampled_image_has_native_shape_and_bad_config_raises() -> None:
    scene = make_scene(np.random.default_rng(1), SceneConfig(texture_size=64, length_m=60))
    img = Renderer(scene, CAM, supersample=2).intensity(np.array([2.0, 0.0, 0.0]), np.eye(3), 0.0)
    assert img.shape == (48, 64) and img.dtype == np.float32 and np.isfinite(img).all() and (img > 0).all()
    with pytest.raises(ConfigError, match="hfov"):
        camera_from_hfov(346, 260, 200.0)
    with pytest.raises(ConfigError, match="lighting"):
        SceneConfig(lighting="noon")
    with pytest.raises(ValueError, match="power of two"):
        make_texture_bank(np.random.default_rng(0), 100)

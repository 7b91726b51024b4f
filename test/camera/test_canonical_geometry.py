"""Canonical-camera stage: where scaled events land, the way back to the sensor, when it applies."""

from __future__ import annotations

import numpy as np
import pytest

from e2depth_ros.camera import CameraSetup, CanonicalCamera, ModelCamera, focal_from_camera_matrix
from e2depth_ros.camera.resample import resample_nan_aware
from e2depth_ros.errors import ConfigError
from e2depth_ros.events.voxel_grid import VoxelGridBuilder, events_to_voxel_grid
from e2depth_ros.types import EventBatch, Window


def _events(n: int, width: int, height: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    x = rng.integers(0, width, n).astype(np.uint16)
    y = rng.integers(0, height, n).astype(np.uint16)
    t = np.sort(rng.integers(0, 50_000_000, n)).astype(np.int64)
    p = rng.choice(np.array([-1, 1], np.int8), n)
    return x, y, t, p


@pytest.mark.parametrize("splat", ["area", "nearest", "bilinear"])
def test_scale_one_is_bit_identical_to_the_sensor_grid(splat: str) -> None:
    x, y, t, p = _events(20_000, 64, 48)
    plain, _ = events_to_voxel_grid(x, y, t, p, 5, 64, 48)
    cam = CanonicalCamera(64, 48, 1.0, splat)
    assert (cam.network_width, cam.network_height) == (64, 48)
    mapped, _ = events_to_voxel_grid(x, y, t, p, 5, 64, 48, pixel_map=cam)
    assert np.array_equal(plain, mapped)


def test_nearest_half_scale_sends_each_2x2_block_to_one_cell() -> None:
    cam = CanonicalCamera(8, 6, 0.5, "nearest")
    ys, xs = np.mgrid[0:6, 0:8]
    cells, weights, inside = cam.map_pixels(xs.ravel().astype(np.uint16), ys.ravel().astype(np.uint16))
    assert weights is None and inside is None and cells.shape == (48, 1)
    np.testing.assert_array_equal(cells[:, 0], (ys.ravel() // 2) * 4 + xs.ravel() // 2)


def _one_event_per_pixel(cam: CanonicalCamera) -> np.ndarray:
    ys, xs = np.mgrid[0 : cam.sensor_height, 0 : cam.sensor_width]
    cells, weights, _ = cam.map_pixels(xs.ravel().astype(np.uint16), ys.ravel().astype(np.uint16))
    grid = np.zeros(cam.network_width * cam.network_height)
    np.add.at(grid, cells.ravel(), 1.0 if weights is None else weights.ravel())
    return grid.reshape(cam.network_height, cam.network_width)


def test_area_splat_is_a_box_filter_with_uniform_density() -> None:
    half_area, half_nearest = CanonicalCamera(40, 30, 0.5, "area"), CanonicalCamera(40, 30, 0.5, "nearest")
    np.testing.assert_allclose(_one_event_per_pixel(half_area), _one_event_per_pixel(half_nearest))  # 4 per cell
    odd = _one_event_per_pixel(CanonicalCamera(200, 100, 0.47, "area"))
    np.testing.assert_allclose(odd[:-1, :-1], 1 / 0.47**2, rtol=1e-9)  # every inner cell gets the same area
    stripes = _one_event_per_pixel(CanonicalCamera(200, 100, 0.47, "nearest"))
    assert stripes[:-1, :-1].std() > 0.5  # nearest alternates 2 and 3 pixels per cell


def test_bilinear_weights_follow_pixel_centres() -> None:
    cam = CanonicalCamera(8, 6, 0.5, "bilinear")
    # x = 3 sits at (3 + 0.5) * 0.5 - 0.5 = 1.25: 3/4 to column 1, 1/4 to column 2; y = 2 at 0.75
    cells, weights, _ = cam.map_pixels(np.array([3], np.uint16), np.array([2], np.uint16))
    grid = np.zeros(cam.network_width * cam.network_height)
    np.add.at(grid, cells[0], weights[0])
    grid = grid.reshape(cam.network_height, cam.network_width)
    expected = np.zeros((3, 4))
    expected[0, 1], expected[0, 2] = 0.75 * 0.25, 0.25 * 0.25
    expected[1, 1], expected[1, 2] = 0.75 * 0.75, 0.25 * 0.75
    np.testing.assert_allclose(grid, expected)
    up = CanonicalCamera(4, 4, 2.0, "bilinear")  # x = 1 -> 2.5 and y = 0 -> 0.5: a quarter to each cell
    cells, weights, _ = up.map_pixels(np.array([1], np.uint16), np.array([0], np.uint16))
    got = {int(c): w for c, w in zip(cells[0], weights[0], strict=True) if w > 0}
    assert got == pytest.approx({2: 0.25, 3: 0.25, 10: 0.25, 11: 0.25})  # rows 0 and 1 of the 8-wide grid


@pytest.mark.parametrize("splat", ["area", "nearest", "bilinear"])
@pytest.mark.parametrize("scale", [0.37, 0.5, 1.6])
def test_transform_keeps_every_event_and_its_weight(splat: str, scale: float) -> None:
    x, y, t, p = _events(5_000, 346, 260, seed=1)
    x[:10], y[:10] = 400, 5  # outside the sensor: dropped and counted, as without the transform
    plain, dropped_plain = events_to_voxel_grid(x, y, t, p, 5, 346, 260)
    cam = CanonicalCamera(346, 260, scale, splat)
    grid, dropped = events_to_voxel_grid(x, y, t, p, 5, cam.network_width, cam.network_height, pixel_map=cam)
    assert grid.shape == (5, round(260 * scale), round(346 * scale))
    assert dropped == dropped_plain == 10
    np.testing.assert_allclose(grid.sum(axis=(1, 2)), plain.sum(axis=(1, 2)), atol=1e-3)


def test_builder_uses_the_network_grid() -> None:
    x, y, t, p = _events(3_000, 346, 260, seed=2)
    batch = EventBatch(x, y, t, p, 346, 260)
    cam = CanonicalCamera(346, 260, 110.0 / 223.0)
    builder = VoxelGridBuilder(5, cam.network_width, cam.network_height, pixel_map=cam)
    grid, _ = builder.build(Window(events=batch, t_start_ns=0, t_end_ns=50_000_000, index=0))
    assert grid.shape == (5, 128, 171)
    nz = grid[grid != 0]
    assert abs(nz.mean()) < 1e-4 and nz.std() == pytest.approx(1.0, abs=1e-4)  # normalised like any grid


def test_to_sensor_returns_the_sensor_shape_and_keeps_invalid_regions() -> None:
    cam = CanonicalCamera(346, 260, 0.5)
    net = np.full((cam.network_height, cam.network_width), 0.4, np.float32)
    net[:20] = np.nan  # invalid top band
    out = cam.to_sensor(net)
    assert out.shape == (260, 346) and out.dtype == np.float32
    assert np.isnan(out[:39]).all()  # rows mapping into the band stay NaN
    assert np.isfinite(out[42:]).all() and np.allclose(out[42:], 0.4)  # the rest is not eaten by the band
    ramp = np.tile(np.arange(cam.network_width, dtype=np.float32), (cam.network_height, 1))
    back = cam.to_sensor(ramp)
    x = np.arange(346)
    np.testing.assert_allclose(back[5, 2:-2], ((x + 0.5) * 0.5 - 0.5)[2:-2], atol=1e-5)  # linear stays linear
    batch = cam.to_sensor(np.stack([ramp, ramp]))
    assert batch.shape == (2, 260, 346)
    with pytest.raises(ConfigError, match="expected"):
        cam.to_sensor(np.zeros((10, 10)))


def test_resample_averages_only_valid_neighbours() -> None:
    img = np.array([[1.0, np.nan], [3.0, 5.0]], np.float32)
    out = resample_nan_aware(img, 1, 1, 2.0)  # one output pixel at the centre of the four
    assert out[0, 0] == pytest.approx(3.0)  # mean of the three valid values
    assert np.isnan(resample_nan_aware(np.full((2, 2), np.nan), 1, 1, 2.0)).all()


def test_setup_decides_when_the_transform_applies() -> None:
    model = ModelCamera(110.0, (173, 130))
    assert CameraSetup(model=model).for_sensor(346, 260) is None  # no input focal length
    assert "not corrected" in CameraSetup(model=model).status()
    assert CameraSetup(input_focal_px=220.0).for_sensor(346, 260) is None  # model camera unknown
    assert CameraSetup(mode="off", model=model, input_focal_px=220.0).for_sensor(346, 260) is None
    assert CameraSetup(model=model, input_focal_px=111.0).for_sensor(173, 130) is None  # within 2 %
    cam = CameraSetup(model=model, input_focal_px=220.0, input_source="parameter").for_sensor(346, 260)
    assert cam is not None and cam.scale == pytest.approx(0.5) and (cam.network_width, cam.network_height) == (173, 130)
    desc = CameraSetup(model=model, input_focal_px=220.0).describe(346, 260)
    assert desc["applied"] and desc["network_resolution"] == [173, 130] and desc["canonical_focal_px"] == 110.0
    with pytest.raises(ConfigError, match="canonical_camera"):
        CameraSetup(mode="on")
    with pytest.raises(ConfigError, match="focal"):
        CameraSetup(input_focal_px=-3.0)
    with pytest.raises(ConfigError, match="splat"):
        CameraSetup(splat="cubic")
    with pytest.raises(ConfigError, match="out of range"):
        CanonicalCamera(346, 260, 1e-4)


def test_focal_from_camera_matrix() -> None:
    assert focal_from_camera_matrix([226.0, 0, 173, 0, 224.0, 130, 0, 0, 1]) == pytest.approx(225.0)
    assert focal_from_camera_matrix([0.0] * 9) is None  # uncalibrated CameraInfo
    with pytest.raises(ConfigError, match="9 values"):
        focal_from_camera_matrix([1.0, 2.0])
    with pytest.raises(ConfigError, match="invalid focal"):
        focal_from_camera_matrix([-1.0, 0, 0, 0, 5.0, 0, 0, 0, 1])

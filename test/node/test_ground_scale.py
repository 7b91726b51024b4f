"""The ground scale stage: the flat ground's depth from the camera's height fixes the depth's metric scale.

With it come the street's bounds: nothing below the horizon is farther than the road, and depth
does not fall going up a column (unless ``monotone_columns`` is off).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from e2depth_ros.camera import CameraSetup, principal_row_from_camera_matrix
from e2depth_ros.depth_encoding import DepthEncoding
from e2depth_ros.errors import ConfigError
from e2depth_ros.ground_scale import GroundScale, GroundScaleConfig
from e2depth_ros.model import DepthEstimator, load_checkpoint
from e2depth_ros.pipeline import DepthPipeline

H, W, F = 120, 160, 110.0
MS, T0 = 1_000_000, 1_000_000_000


def _ground(height_m: float, pitch_deg: float = 0.0, far_m: float = 30.0, cy: float = (H - 1) / 2) -> np.ndarray:
    """(H, W) depth of a flat ground seen from ``height_m``, the rows above it a wall at ``far_m``.

    ``cy``: the principal row, pixel centres at integer rows (a CameraInfo's convention).
    """
    rows = np.arange(H, dtype=np.float64)
    pitch = math.radians(pitch_deg)
    den = math.cos(pitch) * (rows - cy) / F - math.sin(pitch)
    with np.errstate(divide="ignore"):
        z = np.where(den > 0, height_m / np.maximum(den, 1e-9), far_m)
    return np.broadcast_to(np.minimum(z, far_m)[:, None], (H, W)).astype(np.float32)


@pytest.mark.parametrize("pitch_deg", [0.0, -3.0, 2.0])
def test_a_depth_predicted_from_the_wrong_height_is_rescaled_to_the_mounting(pitch_deg: float) -> None:
    """The network guessed 1.6 m; the camera is 2.3 m up: every pixel gets 2.3 / 1.6 x its depth."""
    stage = GroundScale(GroundScaleConfig(camera_height_m=2.3, pitch_deg=pitch_deg))
    predicted = _ground(1.6, pitch_deg)
    assert stage.factor == 1.0  # nothing seen yet: the network's own scale
    assert stage.update(predicted, F)
    assert stage.factor == pytest.approx(2.3 / 1.6, rel=1e-4)
    enc = DepthEncoding()
    log_depth, depth = stage.apply(enc.to_log(predicted).astype(np.float32), predicted, enc, F)
    np.testing.assert_allclose(depth, predicted * 2.3 / 1.6, rtol=1e-4)  # the road is the plane: no bound bites
    np.testing.assert_allclose(enc.to_metric(log_depth), depth, rtol=1e-5)


def test_the_far_end_stays_the_clip_distance_and_the_factor_is_clamped() -> None:
    enc = DepthEncoding()
    stage = GroundScale(GroundScaleConfig(camera_height_m=2.0, max_factor=2.5))
    stage.update(_ground(0.5), F)  # 4x too near: clamped to 2.5x
    assert stage.factor == pytest.approx(2.5)
    far = np.full((H, W), 70.0, np.float32)
    log_depth, depth = stage.apply(enc.to_log(far).astype(np.float32), far, enc, F)
    np.testing.assert_allclose(depth[: H // 2], enc.max_depth)  # 175 m is past what the network can say
    assert log_depth.max() <= 1.0


def test_nothing_below_the_horizon_is_farther_than_the_road() -> None:
    """A hole in the predicted road is capped at the plane; a car, nearer than the road, keeps its depth."""
    enc = DepthEncoding()
    stage = GroundScale(GroundScaleConfig(camera_height_m=1.5, monotone_columns=False))
    road = _ground(1.5)
    stage.update(road, F)
    predicted = road.copy()
    predicted[-10:, :40] = 60.0  # predicted far where the road is 2-3 m away
    predicted[-30:-10, 60:100] = 3.0  # a car
    predicted[:20] = 75.0  # sky: above the horizon, no bound
    _, depth = stage.apply(enc.to_log(predicted).astype(np.float32), predicted, enc, F)
    np.testing.assert_allclose(depth[-10:, :40], road[-10:, :40], rtol=1e-4)
    np.testing.assert_array_equal(depth[-30:-10, 60:100], 3.0)
    np.testing.assert_array_equal(depth[:20], 75.0)


@pytest.mark.parametrize("monotone", [True, False])
def test_near_depth_does_not_fall_going_up_a_column_unless_turned_off(monotone: bool) -> None:
    """Under the top of something 8 m away, pixels predicted at 15 m follow it; sky predicted far keeps its depth."""
    enc = DepthEncoding()
    stage = GroundScale(GroundScaleConfig(camera_height_m=1.5, monotone_columns=monotone, columns_within_m=20.0))
    predicted = _ground(1.5).copy()
    predicted[10:20, 70:80] = 8.0  # the top of something near, above ...
    predicted[20:55, 70:75] = 15.0  # ... pixels predicted at a facade's depth
    predicted[20:55, 75:80] = 60.0  # ... and pixels predicted as far as the sky
    predicted[30, 5] = np.nan  # one invalid pixel does not spread down its column
    stage.update(predicted, F)
    _, depth = stage.apply(enc.to_log(predicted).astype(np.float32), predicted, enc, F)
    np.testing.assert_array_equal(depth[20:55, 75:80], 60.0)
    if monotone:
        np.testing.assert_array_equal(depth[20:55, 70:75], 8.0)
        assert np.isfinite(depth[31:, 5]).all()
    else:
        np.testing.assert_array_equal(depth[20:55, 70:75], 15.0)
        assert np.isnan(depth[30, 5])


def test_the_node_and_cli_settings_map_to_the_stage() -> None:
    assert GroundScaleConfig.for_mounting(0.0, 0.0) is None  # 0 m: off
    plain = GroundScaleConfig.for_mounting(1.4, 1.0, monotone_columns=False)
    assert plain.camera_height_m == 1.4 and plain.pitch_deg == 1.0 and not plain.monotone_columns
    assert "monotone" not in plain.describe()
    street = GroundScaleConfig.for_mounting(1.4, 0.0)
    assert "camera 1.4 m above the ground" in street.describe() and "monotone up columns (< 20 m)" in street.describe()


def test_the_horizon_hangs_on_the_cameras_principal_row() -> None:
    """A camera whose cy is 25 rows above the centre: with its cy the scale is exact, without it off."""
    cy = (H - 1) / 2 - 25
    predicted = _ground(1.6, cy=cy)
    calibrated = GroundScale(GroundScaleConfig(camera_height_m=2.3))
    assert calibrated.update(predicted, F, cy)
    assert calibrated.factor == pytest.approx(2.3 / 1.6, rel=1e-4)
    enc = DepthEncoding()
    _, depth = calibrated.apply(enc.to_log(predicted).astype(np.float32), predicted, enc, F, cy)
    np.testing.assert_allclose(depth, predicted * 2.3 / 1.6, rtol=1e-4)  # the road is the camera's plane
    centred = GroundScale(GroundScaleConfig(camera_height_m=2.3))
    centred.update(predicted, F)
    assert abs(centred.factor / (2.3 / 1.6) - 1) > 0.1  # a horizon 25 rows off misreads the ground band
    explicit = GroundScale(GroundScaleConfig(camera_height_m=2.3, principal_row=cy))
    explicit.update(predicted, F, (H - 1) / 2)  # the setting wins over what the camera says
    assert explicit.factor == pytest.approx(calibrated.factor)


@pytest.mark.parametrize(
    ("k", "height", "expected"),
    [
        ([200.0, 0, 173.0, 0, 201.0, 128.4, 0, 0, 1], 260, 128.4),
        ([200.0, 0, 173.0, 0, 201.0, 128.4, 0, 0, 1], 0, 128.4),  # size unknown: not checked
        ([0.0] * 9, 260, None),  # uncalibrated
        ([200.0, 0, 173.0, 0, 201.0, 300.0, 0, 0, 1], 260, "cy = 300.0 for an image of 260 rows"),
        ([200.0, 0, 173.0, 0, 201.0, float("nan"), 0, 0, 1], 260, "invalid cy"),
        ([200.0, 0, 173.0], 260, "9 values"),
    ],
)
def test_the_principal_row_of_a_camera_matrix(k: list, height: int, expected) -> None:
    if isinstance(expected, str):
        with pytest.raises(ConfigError, match=re.escape(expected)):
            principal_row_from_camera_matrix(k, height)
    else:
        assert principal_row_from_camera_matrix(k, height) == expected


def test_without_a_focal_length_the_depth_comes_back_as_given() -> None:
    enc = DepthEncoding()
    stage = GroundScale(GroundScaleConfig(camera_height_m=1.5))
    predicted = np.full((H, W), 60.0, np.float32)
    log_depth = enc.to_log(predicted).astype(np.float32)
    out_log, out = stage.apply(log_depth, predicted, enc, None)
    assert out is predicted and out_log is log_depth


def test_cars_in_part_of_the_band_and_one_odd_window_do_not_set_the_scale() -> None:
    stage = GroundScale(GroundScaleConfig(camera_height_m=1.5, history=5))
    predicted = _ground(1.0).copy()
    predicted[-18:, : W // 3] = 2.0  # a car across a third of the band
    for _ in range(4):
        stage.update(predicted, F)
    assert stage.factor == pytest.approx(1.5, rel=1e-3)  # the median ignores the car
    blocked = np.full((H, W), 1.0, np.float32)  # one window whose whole band a truck fills
    assert stage.update(blocked, F)
    assert stage.factor == pytest.approx(1.5, rel=1e-3)  # one of five ratios: the median holds
    stage.reset()
    assert stage.factor == 1.0


def test_a_band_without_valid_depth_is_skipped() -> None:
    stage = GroundScale(GroundScaleConfig(camera_height_m=1.5))
    assert not stage.update(np.full((H, W), np.nan, np.float32), F)
    assert stage.factor == 1.0
    looking_up = GroundScale(GroundScaleConfig(camera_height_m=1.5, pitch_deg=40.0))
    assert not looking_up.update(_ground(1.5), F)  # no ground row below the horizon in the band


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"camera_height_m": 0.0}, "camera_height_m"),
        ({"camera_height_m": -1.2}, "camera_height_m"),
        ({"camera_height_m": float("nan")}, "camera_height_m"),
        ({"camera_height_m": 1.5, "pitch_deg": 60.0}, "pitch_deg"),
        ({"camera_height_m": 1.5, "band_fraction": 0.8}, "band_fraction"),
        ({"camera_height_m": 1.5, "history": 0}, "history"),
        ({"camera_height_m": 1.5, "max_factor": 1.0}, "max_factor"),
        ({"camera_height_m": 1.5, "columns_within_m": 0.0}, "columns_within_m"),
    ],
)
def test_bad_settings_are_refused(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        GroundScaleConfig(**kwargs)


def _frames(pipeline: DepthPipeline, batches) -> list:
    return [pipeline.infer(w) for b in batches for w in pipeline.ingest_batch(b)]


def test_the_pipeline_publishes_the_rescaled_depth_and_counts_what_it_cannot_scale(tiny_checkpoint, scene, caplog):
    model = load_checkpoint(tiny_checkpoint).model
    events = [scene.moving_bar(T0, 300 * MS), scene.moving_bar(T0 + 300 * MS, 10 * MS)]
    plain = _frames(DepthPipeline(DepthEstimator(model)), events)
    ground = GroundScaleConfig(camera_height_m=2.0, history=1)
    camera = CameraSetup(input_focal_px=50.0, input_source="test")
    scaled = _frames(DepthPipeline(DepthEstimator(model), camera=camera, ground=ground), events)
    assert len(scaled) == len(plain) == 6
    enc = DepthEncoding()
    for a, b in zip(plain, scaled, strict=True):
        factor = b.extras["ground_scale"]
        assert factor != 1.0
        # the factor is the plane's over this very window's band (history 1), applied with the street's bounds
        probe = GroundScale(ground)
        probe.update(a.depth_m, 50.0)
        assert factor == pytest.approx(probe.factor, rel=1e-5)
        log_depth, depth = probe.apply(a.log_depth, a.depth_m, enc, 50.0)
        np.testing.assert_allclose(b.depth_m, depth, rtol=1e-5)
        np.testing.assert_allclose(b.log_depth, log_depth, atol=1e-6)
        assert (b.depth_m <= a.depth_m * factor * (1 + 1e-5)).all()  # bounds only ever bring depth nearer
    assert "ground_scale" not in plain[0].extras
    # without a focal length the plane is unknown: the depth keeps its scale, with one warning and a count
    blind = DepthPipeline(DepthEstimator(model), ground=ground)
    frames = _frames(blind, events)
    assert all(f.extras["ground_scale"] == 1.0 for f in frames)
    np.testing.assert_array_equal(frames[-1].depth_m, plain[-1].depth_m)
    assert blind.counters().ground_skipped == 6
    assert sum("ground scale: no input focal length" in r.message for r in caplog.records) == 1


def test_the_pipeline_takes_the_cameras_principal_row_only_for_its_image_size(tiny_checkpoint, scene, caplog):
    model = load_checkpoint(tiny_checkpoint).model
    events = [scene.moving_bar(T0, 300 * MS), scene.moving_bar(T0 + 300 * MS, 10 * MS)]
    ground = GroundScaleConfig(camera_height_m=2.0, history=1, max_factor=100.0)  # the tiny model is far off
    camera = CameraSetup(input_focal_px=50.0, input_source="test")

    def run(*principal) -> tuple[DepthPipeline, list]:
        pipeline = DepthPipeline(DepthEstimator(model), camera=camera, ground=ground)
        if principal:
            pipeline.set_principal_row(*principal)
        return pipeline, _frames(pipeline, events)

    plain = _frames(DepthPipeline(DepthEstimator(model), camera=camera), events)
    _, centred = run()
    height = plain[0].depth_m.shape[0]
    cy = height / 2 - 6.0
    _, calibrated = run(cy, height)
    for a, b, c in zip(plain, centred, calibrated, strict=True):
        probe = GroundScale(ground)  # history 1: this window's band against the camera's plane
        assert probe.update(a.depth_m, 50.0, cy)
        assert c.extras["ground_scale"] == pytest.approx(probe.factor, rel=1e-5)
        assert c.extras["ground_scale"] != pytest.approx(b.extras["ground_scale"], rel=1e-3)
    # a calibration for another image size is not used: the centre row, with one warning
    _, other = run(cy, height * 2)
    for a, b in zip(centred, other, strict=True):
        np.testing.assert_array_equal(a.depth_m, b.depth_m)
    assert sum(f"is for {height * 2}-row images" in r.message for r in caplog.records) == 1

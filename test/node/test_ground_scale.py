"""The ground scale stage: the flat ground's depth from the camera's height fixes the depth's metric scale."""

from __future__ import annotations

import math

import numpy as np
import pytest

from e2depth_ros.camera import CameraSetup
from e2depth_ros.depth_encoding import DepthEncoding
from e2depth_ros.errors import ConfigError
from e2depth_ros.ground_scale import GroundScale, GroundScaleConfig
from e2depth_ros.model import DepthEstimator, load_checkpoint
from e2depth_ros.pipeline import DepthPipeline

H, W, F = 120, 160, 110.0
MS, T0 = 1_000_000, 1_000_000_000


def _ground(height_m: float, pitch_deg: float = 0.0, far_m: float = 30.0) -> np.ndarray:
    """(H, W) depth of a flat ground seen from ``height_m``, the rows above it a wall at ``far_m``."""
    rows = np.arange(H) + 0.5
    pitch = math.radians(pitch_deg)
    den = math.cos(pitch) * (rows - H / 2) / F - math.sin(pitch)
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
    log_depth, depth = stage.apply(enc.to_log(predicted).astype(np.float32), predicted, enc)
    np.testing.assert_allclose(depth, predicted * 2.3 / 1.6, rtol=1e-4)
    np.testing.assert_allclose(enc.to_metric(log_depth), depth, rtol=1e-5)


def test_the_far_end_stays_the_clip_distance_and_the_factor_is_clamped() -> None:
    enc = DepthEncoding()
    stage = GroundScale(GroundScaleConfig(camera_height_m=2.0, max_factor=2.5))
    stage.update(_ground(0.5), F)  # 4x too near: clamped to 2.5x
    assert stage.factor == pytest.approx(2.5)
    far = np.full((H, W), 70.0, np.float32)
    log_depth, depth = stage.apply(enc.to_log(far).astype(np.float32), far, enc)
    np.testing.assert_allclose(depth, enc.max_depth)  # 175 m is past what the network can say
    assert log_depth.max() <= 1.0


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
    for a, b in zip(plain, scaled, strict=True):
        factor = b.extras["ground_scale"]
        assert factor != 1.0
        near = a.depth_m * factor < 0.99 * DepthEncoding().max_depth
        np.testing.assert_allclose(b.depth_m[near], a.depth_m[near] * factor, rtol=1e-4)
        # the factor is the plane's over this very window's band (history 1)
        probe = GroundScale(ground)
        probe.update(a.depth_m, 50.0)
        assert factor == pytest.approx(probe.factor, rel=1e-5)
    assert "ground_scale" not in plain[0].extras
    # without a focal length the plane is unknown: the depth keeps its scale, with one warning and a count
    blind = DepthPipeline(DepthEstimator(model), ground=ground)
    frames = _frames(blind, events)
    assert all(f.extras["ground_scale"] == 1.0 for f in frames)
    np.testing.assert_array_equal(frames[-1].depth_m, plain[-1].depth_m)
    assert blind.counters().ground_skipped == 6
    assert sum("ground scale: no input focal length" in r.message for r in caplog.records) == 1

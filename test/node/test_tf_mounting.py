"""``ground_frame``: the node's ground scale takes the camera's mounting from /tf_static messages.

:class:`TfMounting` on real ``tf2_msgs/TFMessage`` objects, and the pipeline switching its
ground scale between windows (``set_ground``) as the node does when the mounting arrives.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from tf2_msgs.msg import TFMessage

from e2depth_ros.camera import CameraSetup
from e2depth_ros.camera_mounting import REFUSED, RESOLVED, WAITING, TfMounting
from e2depth_ros.depth_encoding import DepthEncoding
from e2depth_ros.ground_scale import GroundScale, GroundScaleConfig
from e2depth_ros.model import DepthEstimator, load_checkpoint
from e2depth_ros.pipeline import DepthPipeline

OPTICAL = (-0.5, 0.5, -0.5, 0.5)
MS, T0 = 1_000_000, 1_000_000_000


def pitched_down(deg: float) -> tuple[float, float, float, float]:
    return (0.0, math.sin(math.radians(deg) / 2), 0.0, math.cos(math.radians(deg) / 2))


def test_the_mounting_resolves_once_the_frames_connect_whatever_the_order(transform_stamped) -> None:
    tf = transform_stamped
    m = TfMounting("base_footprint", monotone_columns=False)
    assert (m.state, m.config) == (WAITING, None) and "no /tf_static message" in m.reason
    # robot_state_publisher's message: base_link and the camera, but not the ground frame yet
    changed, refused = m.add_message(
        TFMessage(
            transforms=[
                tf("base_link", "camera_link", (0.1, 0, 1.6), pitched_down(4.0)),
                tf("camera_link", "cam_optical", q=OPTICAL),
            ]
        )
    )
    assert changed and refused == [] and m.state == WAITING and "no frame_id" in m.reason
    assert m.camera_frame_seen("cam_optical") and m.state == WAITING and "no transform connects" in m.reason
    assert not m.camera_frame_seen("cam_optical")  # the same frame again: nothing to do
    changed, _ = m.add_message(TFMessage(transforms=[tf("base_footprint", "base_link", (0, 0, 0.4))]))
    assert changed and m.state == RESOLVED and m.reason == ""
    cfg = m.config
    assert (cfg.camera_height_m, cfg.pitch_deg) == (pytest.approx(2.0), pytest.approx(-4.0))
    assert cfg == GroundScaleConfig(
        camera_height_m=cfg.camera_height_m, pitch_deg=cfg.pitch_deg, monotone_columns=False
    )
    d = m.describe()
    assert (d["source"], d["state"], d["ground_frame"], d["camera_frame"], d["tf_messages"]) == (
        "tf", RESOLVED, "base_footprint", "cam_optical", 2
    )  # fmt: skip
    assert d["height_m"] == pytest.approx(2.0) and d["pitch_deg"] == pytest.approx(-4.0)
    assert "base_footprint -> cam_optical" in m.status_line() and "height 2.000 m" in m.status_line()


def test_malformed_transforms_are_counted_and_the_good_ones_kept(transform_stamped) -> None:
    tf = transform_stamped
    m = TfMounting("base_footprint", "cam_optical")
    changed, refused = m.add_message(
        TFMessage(
            transforms=[
                tf("base_footprint", "cam_optical", (0, 0, 1.5), OPTICAL),
                tf("base_footprint", "imu", q=(0.0, 0.0, 0.0, 0.0)),
                tf("odom", "odom"),
            ]
        )
    )
    assert changed and m.state == RESOLVED and m.config.camera_height_m == pytest.approx(1.5)
    assert len(refused) == 2 and "not a quaternion" in refused[0] and "to itself" in refused[1]
    assert m.describe()["bad_transforms"] == 2


def test_a_refused_mounting_turns_the_scale_off_and_a_fixed_one_back_on(transform_stamped) -> None:
    tf = transform_stamped
    m = TfMounting("base_footprint", "cam_optical")
    m.add_message(TFMessage(transforms=[tf("base_footprint", "cam_optical", (0, 0, 1.5), OPTICAL)]))
    assert m.state == RESOLVED
    rolled = (math.sin(math.radians(20) / 2), 0.0, 0.0, math.cos(math.radians(20) / 2))  # about the body x axis
    changed, _ = m.add_message(TFMessage(transforms=[tf("base_footprint", "cam_mount", (0, 0, 1.5), rolled),
                                                     tf("cam_mount", "cam_optical", q=OPTICAL)]))  # fmt: skip
    assert changed and (m.state, m.config) == (REFUSED, None) and "rolled" in m.reason
    assert "height_m" not in m.describe() and "ground scale off, refused" in m.status_line()
    changed, _ = m.add_message(TFMessage(transforms=[tf("base_footprint", "cam_mount", (0, 0, 1.2))]))
    assert changed and m.state == RESOLVED and m.config.camera_height_m == pytest.approx(1.2)
    changed, _ = m.add_message(TFMessage(transforms=[tf("base_footprint", "cam_mount", (0, 0, 250.0))]))
    assert changed and m.state == REFUSED and "camera_height_m must be in" in m.reason  # beyond the stage's range


def _frames(pipeline: DepthPipeline, batches, switch: dict | None = None) -> list:
    """Infer every window; ``switch``: {window index: ground settings to set before inferring it}."""
    out = []
    for batch in batches:
        for window in pipeline.ingest_batch(batch):
            if switch and len(out) in switch:
                pipeline.set_ground(switch[len(out)])
            out.append(pipeline.infer(window))
    return out


def test_the_pipeline_switches_its_ground_scale_between_windows(tiny_checkpoint, scene) -> None:
    """Off for 2 windows, on (a fresh scale) for 3, the same settings again (kept), then off."""
    model = load_checkpoint(tiny_checkpoint).model
    events = [scene.moving_bar(T0, 400 * MS), scene.moving_bar(T0 + 400 * MS, 10 * MS)]
    camera = CameraSetup(input_focal_px=50.0, input_source="test")
    ground = GroundScaleConfig(camera_height_m=2.0, history=2)
    plain = _frames(DepthPipeline(DepthEstimator(model), camera=camera), events)
    pipeline = DepthPipeline(DepthEstimator(model), camera=camera)
    switched = _frames(pipeline, events, {2: ground, 4: GroundScaleConfig(camera_height_m=2.0, history=2), 6: None})
    assert len(switched) == len(plain) == 8
    probe, enc = GroundScale(ground), DepthEncoding()
    for k, (a, b) in enumerate(zip(plain, switched, strict=True)):
        if 2 <= k < 6:  # one stage from window 2 on: equal settings at window 4 keep its history
            probe.update(a.depth_m, 50.0)
            _, depth = probe.apply(a.log_depth, a.depth_m, enc, 50.0)
            assert b.extras["ground_scale"] == pytest.approx(probe.factor, rel=1e-6) != 1.0
            np.testing.assert_allclose(b.depth_m, depth, rtol=1e-5)
        else:
            assert "ground_scale" not in b.extras
            np.testing.assert_array_equal(b.depth_m, a.depth_m)  # the network's state never saw the switch
    assert pipeline.counters().ground_scale == 1.0

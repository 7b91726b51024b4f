"""Depth -> sensor_msgs conversion: NaN policy, 32FC1 layout, fixed-range colours, camera_info."""

from __future__ import annotations

import re

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CameraInfo, Image

from e2depth_ros.errors import ConfigError
from e2depth_ros.node.camera_info import camera_info_for, load_camera_info
from e2depth_ros.node.image_conversion import (
    colorize_log_depth,
    depth_image,
    header,
    mask_invalid,
    rgb_image,
    stamp_to_ns,
)


def test_mask_invalid_nans_out_of_range_and_non_finite_only():
    d = np.array([[np.nan, np.inf, 1.0, 1.97], [10.0, 80.0, 80.0000001, 95.0]], np.float32)
    out = mask_invalid(d, 1.97, 80.0)
    assert np.isnan(out[0, :3]).all() and np.isnan(out[1, 3])
    # valid values are untouched; float rounding at the range end is clipped, not dropped
    np.testing.assert_array_equal(out[0, 3:], np.float32([1.97]))
    np.testing.assert_array_equal(out[1, :3], np.float32([10.0, 80.0, 80.0]))
    assert np.isfinite(d[1, 0]) and out is not d


def test_mask_invalid_applies_no_event_mask():
    d = np.full((2, 3), 5.0, np.float32)
    no_events = np.array([[True, False, False], [False, False, True]])
    out = mask_invalid(d, 2.0, 80.0, no_events)
    np.testing.assert_array_equal(np.isnan(out), no_events)


def test_depth_image_is_32fc1_little_endian_and_roundtrips_through_cdr():
    d = np.arange(12, dtype=np.float32).reshape(3, 4) + 2.0
    d[1, 2] = np.nan
    msg = depth_image(d, header(1_500_000_000_123_456_789, "davis_left"))
    back = deserialize_message(serialize_message(msg), Image)
    assert (back.height, back.width, back.encoding, back.is_bigendian, back.step) == (3, 4, "32FC1", 0, 16)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (1_500_000_000, 123_456_789)
    assert back.header.frame_id == "davis_left"
    arr = np.frombuffer(bytes(back.data), "<f4").reshape(3, 4)
    np.testing.assert_array_equal(arr, d)
    assert stamp_to_ns(back.header.stamp) == 1_500_000_000_123_456_789


def test_colormap_uses_a_fixed_range_and_blacks_out_invalid():
    ld = np.array([[0.0, 0.5, 1.0], [0.0, 1.0, np.nan]], np.float32)
    valid = np.array([[True, True, True], [True, True, False]])
    rgb = colorize_log_depth(ld, valid)
    assert rgb.dtype == np.uint8 and rgb.shape == (2, 3, 3)
    # same log depth -> same colour regardless of the other pixels (no per-frame min-max)
    np.testing.assert_array_equal(rgb[0, 0], rgb[1, 0])
    np.testing.assert_array_equal(colorize_log_depth(np.zeros((1, 1), np.float32))[0, 0], rgb[0, 0])
    near, far = colorize_log_depth(np.array([[0.15, 0.85]], np.float32))[0].astype(int)
    assert near[0] > near[2] and far[2] > far[0]  # near is red, far is blue
    np.testing.assert_array_equal(rgb[1, 2], [0, 0, 0])
    msg = rgb_image(rgb, header(0, "f"))
    assert (msg.encoding, msg.step, len(msg.data)) == ("rgb8", 9, 18)


def test_camera_info_from_calibration_file_carries_the_depth_header(tmp_path, write_calibration):
    info = load_camera_info(write_calibration(tmp_path / "davis.yaml", 346, 260))
    assert (info.width, info.height, info.distortion_model) == (346, 260, "plumb_bob")
    assert info.k[0] == pytest.approx(224.9) and info.p[6] == pytest.approx(130.0) and len(info.d) == 5
    hdr = header(42_000_000_007, "davis_left")
    out = camera_info_for(info, hdr)
    assert out.header == hdr and list(out.k) == list(info.k)
    assert isinstance(out, CameraInfo) and out is not info


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("image_width: 3\n", r"davis.yaml.*missing or malformed entry 'image_height'"),
        (None, "camera_matrix has 2"),
        ("[1, 2]\n", "not a camera_calibration YAML mapping"),
    ],
)
def test_bad_calibration_files_raise_config_error(tmp_path, write_calibration, text, match):
    path = write_calibration(tmp_path / "davis.yaml", 346, 260)
    if text is None:
        text = re.sub(r"(camera_matrix: \{rows: 3, cols: 3, data: )\[[^\]]*\]", r"\1[1, 2]", path.read_text())
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_camera_info(path)


def test_missing_calibration_file_names_it(tmp_path):
    with pytest.raises(ConfigError, match=r"nope\.yaml"):
        load_camera_info(tmp_path / "nope.yaml")

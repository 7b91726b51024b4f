"""~/points: unprojection against hand-computed points of a 3 x 2 depth image, message layout, event counts."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2, PointField

from e2depth_ros.errors import ConfigError
from e2depth_ros.node.image_conversion import header
from e2depth_ros.node.point_cloud import Intrinsics, Unprojector, event_counts, point_cloud2

NAN = np.nan
# fx = 2, fy = 4, cx = 1, cy = 0.5 on a 3 x 2 image; one invalid pixel
K = [2.0, 0.0, 1.0, 0.0, 4.0, 0.5, 0.0, 0.0, 1.0]
DEPTH = np.array([[1.0, 2.0, NAN], [4.0, 5.0, 6.0]], np.float32)
# X = (u - 1) Z / 2, Y = (v - 0.5) Z / 4, worked out by hand
EXPECTED = np.array(
    [
        [[-0.5, -0.125, 1.0], [0.0, -0.25, 2.0], [NAN, NAN, NAN]],
        [[-2.0, 0.5, 4.0], [0.0, 0.625, 5.0], [3.0, 0.75, 6.0]],
    ],
    np.float32,
)


def test_organised_points_are_the_pinhole_unprojection():
    points = Unprojector().points(DEPTH, Intrinsics.from_k(K, 3, 2))
    assert points.shape == (2, 3, 3) and points.dtype == np.float32
    np.testing.assert_array_equal(points, EXPECTED)


def test_dropping_keeps_the_valid_points_in_row_major_order_with_their_intensity():
    counts = event_counts(np.array([0, 0, 2, 1, 2]), np.array([1, 1, 0, 5, 1]), 3, 2)  # (1, 5) is outside
    np.testing.assert_array_equal(counts, [[0, 0, 1], [2, 0, 1]])
    points = Unprojector().points(DEPTH, Intrinsics.from_k(K, 3, 2), counts, organized=False)
    valid = EXPECTED[np.isfinite(DEPTH)]
    np.testing.assert_array_equal(points[:, :3], valid)
    np.testing.assert_array_equal(points[:, 3], [0, 0, 2, 0, 1])


def test_rays_are_cached_per_intrinsics():
    unproject = Unprojector()
    intr = Intrinsics.from_k(K, 3, 2)
    first = unproject.rays(intr)
    assert unproject.rays(intr) is first
    other = unproject.rays(Intrinsics.from_k([4.0, 0, 1.0, 0, 4.0, 0.5, 0, 0, 1], 3, 2))
    np.testing.assert_array_equal(other[0], [-0.25, 0.0, 0.25])


@pytest.mark.parametrize("organized", [True, False])
def test_point_cloud2_layout_survives_cdr(organized):
    counts = np.arange(6, dtype=np.float32).reshape(2, 3)
    points = Unprojector().points(DEPTH, Intrinsics.from_k(K, 3, 2), counts, organized=organized)
    msg = deserialize_message(serialize_message(point_cloud2(points, header(1_500_000_000, "cam"))), PointCloud2)
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        ("x", 0, PointField.FLOAT32, 1),
        ("y", 4, PointField.FLOAT32, 1),
        ("z", 8, PointField.FLOAT32, 1),
        ("intensity", 12, PointField.FLOAT32, 1),
    ]
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (1, 500_000_000, "cam")
    assert (msg.height, msg.width) == ((2, 3) if organized else (1, 5))
    assert (msg.point_step, msg.row_step, msg.is_bigendian) == (16, 16 * msg.width, False)
    assert msg.is_dense == (not organized)  # the organised cloud keeps the invalid pixel as NaN
    back = np.frombuffer(bytes(msg.data), "<f4").reshape(msg.height, msg.width, 4)
    np.testing.assert_array_equal(back.reshape(points.shape), points)


def test_xyz_only_cloud_has_three_fields():
    msg = point_cloud2(Unprojector().points(DEPTH, Intrinsics.from_k(K, 3, 2)), header(0, "cam"))
    assert [f.name for f in msg.fields] == ["x", "y", "z"] and msg.point_step == 12 and len(msg.data) == 6 * 12


def test_bad_intrinsics_and_sizes_are_refused():
    with pytest.raises(ConfigError, match="no positive focal lengths"):
        Intrinsics.from_k([0.0] * 9, 3, 2)
    with pytest.raises(ConfigError, match=r"depth image is 3x2 but the intrinsics are for 4x2"):
        Unprojector().points(DEPTH, Intrinsics.from_k(K, 4, 2))

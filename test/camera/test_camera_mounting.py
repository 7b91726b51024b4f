"""The camera's height and pitch read off a robot's static transforms (REP 103 / 105 frames).

The trees are built the way robots publish them: ``base_footprint`` on the ground, ``base_link``
above it, a ``camera_link`` (x forward, z up) pitched about its y axis, and the optical frame
under it with the usual rotation (-0.5, 0.5, -0.5, 0.5).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from e2depth_ros.camera_mounting import (
    MAX_ROLL_DEG,
    MountingError,
    NotConnectedError,
    TransformTree,
    mounting_from_pose,
    rotation_matrix,
)
from e2depth_ros.ground_scale import GroundScale, GroundScaleConfig

OPTICAL = (-0.5, 0.5, -0.5, 0.5)  # camera_link (x forward, z up) -> *_optical_frame (z forward, y down)


def _about(axis: str, deg: float) -> tuple[float, float, float, float]:
    s, c = math.sin(math.radians(deg) / 2), math.cos(math.radians(deg) / 2)
    return {"x": (s, 0.0, 0.0, c), "y": (0.0, s, 0.0, c), "z": (0.0, 0.0, s, c)}[axis]


def _robot(pitch_down_deg: float = 0.0, roll_deg: float = 0.0, yaw_deg: float = 0.0) -> TransformTree:
    """base_footprint -> base_link (0.3 m up, yawed) -> camera_link (pitched, rolled) -> camera_optical_frame."""
    tree = TransformTree()
    tree.set("base_footprint", "base_link", (0.0, 0.0, 0.3), _about("z", yaw_deg))
    tree.set("base_link", "camera_mount", (0.2, 0.0, 1.7), _about("y", pitch_down_deg))  # +y tilts x down
    tree.set("camera_mount", "camera_link", (0.05, 0.0, 0.1), _about("x", roll_deg))
    tree.set("camera_link", "camera_optical_frame", (0.0, 0.0, 0.0), OPTICAL)
    return tree


def test_rotation_matrix_is_a_rotation_and_turns_the_right_way() -> None:
    rz = rotation_matrix(_about("z", 90.0))
    np.testing.assert_allclose(rz @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)  # x -> y
    r = rotation_matrix((0.3, -0.2, 0.5, 0.9))  # not normalised: normalised here
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    optical = rotation_matrix(OPTICAL)
    np.testing.assert_allclose(optical @ [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], atol=1e-12)  # optical z = body x
    np.testing.assert_allclose(optical @ [0.0, 1.0, 0.0], [0.0, 0.0, -1.0], atol=1e-12)  # optical y = down
    for bad in ((0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0), (0.0, 0.0, 1.0)):
        with pytest.raises(MountingError, match="not a quaternion"):
            rotation_matrix(bad)


@pytest.mark.parametrize("pitch_down_deg", [0.0, 8.0, -4.0])
def test_height_and_pitch_of_a_camera_on_a_robot(pitch_down_deg: float) -> None:
    rot, trans = _robot(pitch_down_deg, yaw_deg=30.0).pose("base_footprint", "camera_optical_frame")
    m = mounting_from_pose(rot, trans)
    p = math.radians(pitch_down_deg)
    # 0.3 + 1.7 up, then the mount's (0.05, 0, 0.1) offset turned by its pitch
    assert m.height_m == pytest.approx(2.0 - 0.05 * math.sin(p) + 0.1 * math.cos(p), abs=1e-12)
    assert m.pitch_deg == pytest.approx(-pitch_down_deg, abs=1e-9)  # above the horizon: tilted down < 0
    assert m.roll_deg == pytest.approx(0.0, abs=1e-9)
    assert m.describe() == f"height {m.height_m:.3f} m, pitch {-pitch_down_deg + 0.0:+.2f} deg, roll +0.00 deg"


@pytest.mark.parametrize("pitch_down_deg", [0.0, 6.0, -3.0])
def test_the_mounting_puts_the_ground_scales_plane_where_the_rays_meet_the_ground(pitch_down_deg: float) -> None:
    """Cast each row's centre ray through the looked-up pose onto z = 0: the stage's plane has that depth."""
    rot, trans = _robot(pitch_down_deg).pose("base_footprint", "camera_optical_frame")
    m = mounting_from_pose(rot, trans)
    height, focal, cy = 120, 110.0, 59.5
    plane = GroundScale(GroundScaleConfig(camera_height_m=m.height_m, pitch_deg=m.pitch_deg))._ground_rows(
        height, focal, cy
    )
    for v in range(height):
        ray = rot @ np.array([0.0, (v - cy) / focal, 1.0])  # unit depth along the optical axis
        if ray[2] >= -1e-9:
            assert math.isnan(plane[v])  # at or above the horizon: the ray never meets the ground
            continue
        assert plane[v] == pytest.approx(-trans[2] / ray[2], rel=1e-9)


def test_frames_joined_under_another_root_and_with_leading_slashes() -> None:
    """tf2 looks up through the common root (here base_link) and strips a leading '/'."""
    tree = TransformTree()
    tree.set("/base_link", "base_footprint", (0.0, 0.0, -0.3), (0.0, 0.0, 0.0, 1.0))
    tree.set("base_link", "camera_link", (0.2, 0.0, 1.7), _about("y", 5.0))
    tree.set("camera_link", "/cam_optical", (0.0, 0.0, 0.0), OPTICAL)
    m = mounting_from_pose(*tree.pose("base_footprint", "/cam_optical"))
    assert m.height_m == pytest.approx(2.0) and m.pitch_deg == pytest.approx(-5.0)


def test_a_link_is_replaced_by_a_newer_transform_and_the_same_one_changes_nothing() -> None:
    tree = _robot()
    assert not tree.set("base_footprint", "base_link", (0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0))
    assert tree.set("base_footprint", "base_link", (0.0, 0.0, 0.8), (0.0, 0.0, 0.0, 1.0))
    assert len(tree) == 4
    assert mounting_from_pose(*tree.pose("base_footprint", "camera_optical_frame")).height_m == pytest.approx(2.6)


def test_unconnected_frames_say_which_frames_are_known_until_the_link_arrives() -> None:
    tree = TransformTree()
    tree.set("base_link", "camera_link", (0.0, 0.0, 1.5), (0.0, 0.0, 0.0, 1.0))
    tree.set("camera_link", "camera_optical_frame", (0.0, 0.0, 0.0), OPTICAL)
    known = "base_link, camera_link, camera_optical_frame"
    with pytest.raises(
        NotConnectedError, match=rf"no transform connects 'base_footprint' and 'camera_optical_frame'.*{known}"
    ):
        tree.pose("base_footprint", "camera_optical_frame")
    tree.set("base_footprint", "base_link", (0.0, 0.0, 0.25), (0.0, 0.0, 0.0, 1.0))
    assert mounting_from_pose(*tree.pose("base_footprint", "camera_optical_frame")).height_m == pytest.approx(1.75)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (("a", "a", (0, 0, 0), (0, 0, 0, 1)), "to itself"),
        (("a", "", (0, 0, 0), (0, 0, 0, 1)), "is empty"),
        (("a", "b", (0, math.inf, 0), (0, 0, 0, 1)), "not 3 finite numbers"),
        (("a", "b", (0, 0), (0, 0, 0, 1)), "not 3 finite numbers"),
        (("a", "b", (0, 0, 0), (0, 0, 0, 0)), "not a quaternion"),
    ],
)
def test_malformed_transforms_are_refused(args: tuple, match: str) -> None:
    tree = TransformTree()
    with pytest.raises(MountingError, match=match):
        tree.set(*args)
    assert len(tree) == 0


def test_a_cycle_in_the_transforms_is_an_error_not_a_hang() -> None:
    tree = TransformTree()
    tree.set("a", "b", (0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))
    tree.set("b", "a", (0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))
    with pytest.raises(MountingError, match="cycle"):
        tree.pose("ground", "a")


def test_a_small_roll_is_reported_and_a_larger_one_refused() -> None:
    m = mounting_from_pose(*_robot(roll_deg=3.0).pose("base_footprint", "camera_optical_frame"))
    assert abs(m.roll_deg) == pytest.approx(3.0, abs=1e-9)
    with pytest.raises(MountingError, match=rf"rolled [+-]{MAX_ROLL_DEG + 2:.1f} deg.*optical frame"):
        mounting_from_pose(*_robot(roll_deg=MAX_ROLL_DEG + 2).pose("base_footprint", "camera_optical_frame"))
    with pytest.raises(MountingError, match=r"rolled [+-]180.0 deg"):  # mounted upside down
        mounting_from_pose(*_robot(roll_deg=180.0).pose("base_footprint", "camera_optical_frame"))


def test_a_body_frame_named_as_the_camera_and_a_camera_below_the_ground_are_refused() -> None:
    tree = _robot()
    with pytest.raises(MountingError, match=r"'camera_link' is pitched \+90.0 deg.*optical frame"):
        mounting_from_pose(*tree.pose("base_footprint", "camera_link"), "camera_link")  # its z is up
    tree.set("base_footprint", "base_link", (0.0, 0.0, -2.5), (0.0, 0.0, 0.0, 1.0))
    with pytest.raises(MountingError, match="not above it"):
        mounting_from_pose(*tree.pose("base_footprint", "camera_optical_frame"))

"""The canonical-camera options shared by ``replay``, ``evaluate``, ``predict`` and ``train``."""

from __future__ import annotations

import argparse

from e2depth_ros.camera.canonical import SPLAT_MODES
from e2depth_ros.camera.intrinsics import CAMERA_MODES

__all__ = ["add_camera_arguments", "camera_options"]


def add_camera_arguments(parser: argparse.ArgumentParser, *, camera_info: bool = True) -> None:
    """``--canonical-camera``, ``--focal-px``, ``--canonical-focal-px``, ``--splat`` (and ``--camera-info-topic``)."""
    group = parser.add_argument_group("camera (canonical-camera transform)")
    group.add_argument(
        "--canonical-camera",
        choices=CAMERA_MODES,
        default="auto",
        help="auto: run the network in the checkpoint's training camera when both focal lengths are known",
    )
    group.add_argument(
        "--focal-px", type=float, default=0.0, help="input focal length in px (default: from the camera_info)"
    )
    group.add_argument(
        "--canonical-focal-px",
        type=float,
        default=0.0,
        help="override the checkpoint's training focal length in px",
    )
    group.add_argument("--splat", choices=SPLAT_MODES, default="area", help="sub-pixel placement of events")
    if camera_info:
        from e2depth_ros.evaluation.bag import DEFAULT_CAMERA_INFO_TOPIC

        group.add_argument(
            "--camera-info-topic", default=DEFAULT_CAMERA_INFO_TOPIC, help="sensor_msgs/CameraInfo topic in the bag"
        )


def camera_options(args: argparse.Namespace) -> dict:
    """The ``ReplayConfig`` fields of :func:`add_camera_arguments`'s options (replay and evaluate read bags alike)."""
    return {
        "canonical_camera": args.canonical_camera,
        "focal_px": args.focal_px,
        "canonical_focal_px": args.canonical_focal_px,
        "camera_info_topic": args.camera_info_topic,
        "splat": args.splat,
    }

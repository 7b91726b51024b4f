"""The node's side of ``ground_frame``: the ``/tf_static`` subscription's QoS and message type.

A robot's ``robot_state_publisher`` (or a ``static_transform_publisher``) latches the fixed
joints on ``/tf_static``.  The node feeds every message to a
:class:`~e2depth_ros.camera_mounting.TfMounting` on its executor thread, and hands a new mounting
to the pipeline (``set_ground``), which applies it between windows.  Moving joints (``/tf``) are
not followed: a camera on a pan-tilt unit has no fixed mounting to scale by.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from e2depth_ros.camera_mounting import TF_STATIC_TOPIC

__all__ = ["TF_MESSAGE", "TF_STATIC_TOPIC", "tf_static_qos"]

TF_MESSAGE = "tf2_msgs/msg/TFMessage"


def tf_static_qos() -> QoSProfile:
    """tf2_ros' static listener profile: reliable, transient local (latched transforms reach late joiners)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=100,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )

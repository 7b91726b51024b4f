"""Publisher QoS per topic, chosen as ``ros2 bag play`` does, with sensor data best effort.

rosbag2 replays a topic with the reliability and durability its publishers offered while
recording, when they all offered the same (the bag metadata keeps those offers).  When the
bag has no offers (``rosbags-convert`` output, ROS 1 bags) or they disagree, sensor streams
(events, images, camera_info, IMU, point clouds) are played best effort, as their drivers
publish them, and everything else reliable; ``/tf_static`` is latched (reliable, transient
local), as tf2's static broadcaster offers it, since its subscribers ask for that and hear
nothing from a volatile publisher.  A reliable subscriber hears nothing from a best-effort
publisher, hence ``--reliability`` to force one for every topic.
"""

from __future__ import annotations

from collections.abc import Sequence

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from e2depth_ros.camera_mounting import TF_STATIC_TOPIC
from e2depth_ros.errors import ConfigError

__all__ = ["RELIABILITY_CHOICES", "SENSOR_TYPES", "playback_qos"]

RELIABILITY_CHOICES = ("auto", "reliable", "best_effort")

#: message types played best effort when the bag records no usable offer
SENSOR_TYPES = frozenset(
    {
        "dvs_msgs/msg/EventArray",
        "event_camera_msgs/msg/EventPacket",
        "sensor_msgs/msg/Image",
        "sensor_msgs/msg/CompressedImage",
        "sensor_msgs/msg/CameraInfo",
        "sensor_msgs/msg/Imu",
        "sensor_msgs/msg/PointCloud2",
        "sensor_msgs/msg/LaserScan",
    }
)
_DEPTH = 100  #: publisher history: a burst of due messages (a late start, rate > 1) is not cut short


def _recorded(offers: Sequence) -> tuple[ReliabilityPolicy, DurabilityPolicy] | None:
    """The (reliability, durability) every recorded offer agrees on, else None (rosbags ``Qos`` tuples)."""
    pairs = {(o.reliability.name, o.durability.name) for o in offers}
    if len(pairs) != 1:
        return None
    reliability, durability = pairs.pop()
    if reliability not in ("RELIABLE", "BEST_EFFORT") or durability not in ("VOLATILE", "TRANSIENT_LOCAL"):
        return None
    return ReliabilityPolicy[reliability], DurabilityPolicy[durability]


def playback_qos(
    msgtype: str, offers: Sequence = (), reliability: str = "auto", topic: str = ""
) -> tuple[QoSProfile, str]:
    """The publisher profile for one topic and a word on where it came from (for the start-up log)."""
    if reliability not in RELIABILITY_CHOICES:
        msg = f"reliability must be one of {RELIABILITY_CHOICES}, got {reliability!r}"
        raise ConfigError(msg)
    recorded = _recorded(offers)
    if recorded is not None:
        rel, dur = recorded
        source = "recorded offer"
    elif topic == TF_STATIC_TOPIC:
        rel, dur, source = ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, "static transforms default"
    else:
        sensor = msgtype in SENSOR_TYPES
        rel = ReliabilityPolicy.BEST_EFFORT if sensor else ReliabilityPolicy.RELIABLE
        dur = DurabilityPolicy.VOLATILE
        source = "sensor data default" if sensor else "default"
    if reliability != "auto":
        rel = ReliabilityPolicy.RELIABLE if reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT
        source = "--reliability"
    profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=_DEPTH, reliability=rel, durability=dur)
    return profile, f"{rel.name.lower()}, {dur.name.lower()} ({source})"

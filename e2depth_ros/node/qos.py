"""QoS profiles of the depth node, chosen by name from one table.

Both event drivers (libcaer_driver, metavision_driver) publish best-effort, and a
reliable subscriber receives *nothing* from a best-effort publisher, so the input
defaults to best-effort (sensor-data style) with a deeper queue: drivers send up to
~1000 packets/s.  Outputs are reliable: a reliable publisher matches both reliable
and best-effort subscribers (rviz, ``ros2 topic echo``).
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from e2depth_ros.errors import ConfigError

__all__ = ["DEFAULT_EVENTS_DEPTH", "RELIABILITY", "events_qos", "output_qos"]

#: ``reliability`` parameter value -> rclpy policy
RELIABILITY: dict[str, ReliabilityPolicy] = {
    "best_effort": ReliabilityPolicy.BEST_EFFORT,
    "reliable": ReliabilityPolicy.RELIABLE,
    "system_default": ReliabilityPolicy.SYSTEM_DEFAULT,
}

#: input queue length: about 0.1 s of 1 kHz driver packets
DEFAULT_EVENTS_DEPTH = 100


def events_qos(reliability: str = "best_effort", depth: int = DEFAULT_EVENTS_DEPTH) -> QoSProfile:
    """Subscription profile for the event stream: KEEP_LAST ``depth``, volatile."""
    if reliability not in RELIABILITY:
        msg = f"reliability must be one of {sorted(RELIABILITY)}, got {reliability!r}"
        raise ConfigError(msg)
    if depth < 1:
        msg = f"qos_depth must be >= 1, got {depth!r}"
        raise ConfigError(msg)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=RELIABILITY[reliability],
        durability=DurabilityPolicy.VOLATILE,
    )


def output_qos(depth: int = 10) -> QoSProfile:
    """Publisher profile for depth, camera_info, colour and stats: reliable, KEEP_LAST ``depth``."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )

"""What playback would publish, in-process: bytes per bag format, the time window, topics, QoS choice."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bags import T0_NS, random_scene, write_scene_bag

from e2depth_ros.errors import BagError
from e2depth_ros.play.source import PlaybackSource

EVENTS = "/davis/left/events"
DEPTH = "/davis/left/depth_image_raw"


@pytest.fixture(scope="module")
def mcap_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_scene_bag(tmp_path_factory.mktemp("src") / "bag", seconds=1.0)


def test_window_and_topics(mcap_bag: Path) -> None:
    from rosbags.highlevel import AnyReader

    with AnyReader([mcap_bag]) as reader:
        everything = [(c.topic, t, bytes(r)) for c, t, r in reader.messages()]
        first = reader.start_time
    with PlaybackSource(mcap_bag) as source:
        assert [(m.topic, m.bag_ns, m.raw) for m in source.messages()] == everything  # ROS 2: bytes untouched
        assert [(m.topic, m.bag_ns) for m in source.messages()] == [(t, s) for t, s, _ in everything]  # again: loops
    lo, hi = first + 200_000_000, first + 500_000_000
    with PlaybackSource(mcap_bag, topics=[EVENTS], start_s=0.2, duration_s=0.3) as source:
        got = [(m.topic, m.bag_ns) for m in source.messages()]
    assert got == [(t, s) for t, s, _ in everything if t == EVENTS and lo <= s < hi] and got
    with pytest.raises(BagError, match=r"has no topic \['/nope'\]; topics: \["):
        PlaybackSource(mcap_bag, topics=["/nope"])
    with pytest.raises(BagError, match="duration > 0"):
        PlaybackSource(mcap_bag, duration_s=0.0)


def test_sqlite3_and_ros1_bags_play_as_cdr(tmp_path: Path) -> None:
    """A ROS 1 bag's events become the CDR our encoder writes; its images the CDR rosbags writes."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin, Writer

    import msg_adapters
    from e2depth_ros.sim.bag_writer import make_typestore

    store = make_typestore()
    batches = [random_scene(0.1, 32, 24, seed=k) for k in range(3)]
    image = store.types["sensor_msgs/msg/Image"](
        header=store.types["std_msgs/msg/Header"](
            stamp=store.types["builtin_interfaces/msg/Time"](sec=T0_NS // 10**9, nanosec=5), frame_id="cam"
        ),
        height=2, width=2, encoding="32FC1", is_bigendian=0, step=8, data=np.arange(16, dtype=np.uint8),
    )  # fmt: skip
    cdr_image = bytes(store.serialize_cdr(image, "sensor_msgs/msg/Image"))
    with Writer(tmp_path / "db", version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        ev = writer.add_connection(EVENTS, msg_adapters.DVS_EVENT_ARRAY, typestore=store)
        dc = writer.add_connection(DEPTH, "sensor_msgs/msg/Image", typestore=store)
        for k, b in enumerate(batches):
            writer.write(ev, T0_NS + k, msg_adapters.encode_event_array(b))
        writer.write(dc, T0_NS + 10, cdr_image)
    with Writer1(tmp_path / "old.bag") as writer:
        ev = writer.add_connection(EVENTS, msg_adapters.DVS_EVENT_ARRAY, typestore=store)
        dc = writer.add_connection(DEPTH, "sensor_msgs/msg/Image", typestore=store)
        for k, b in enumerate(batches):
            writer.write(ev, T0_NS + k, msg_adapters.encode_event_array_ros1(b))
        writer.write(dc, T0_NS + 10, bytes(store.serialize_ros1(image, "sensor_msgs/msg/Image")))
    expected = [(EVENTS, msg_adapters.encode_event_array(b)) for b in batches] + [(DEPTH, cdr_image)]
    for bag in (tmp_path / "db", tmp_path / "old.bag"):
        with PlaybackSource(bag) as source:
            assert [(m.topic, m.raw) for m in source.messages()] == expected, bag


def test_qos_follows_recorded_offers_else_sensor_best_effort() -> None:
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    from e2depth_ros.play.qos import playback_qos

    def offer(rel, dur):
        t = QosTime(0, 0)
        return Qos(QosHistory.KEEP_LAST, 10, rel, dur, t, t, QosLiveliness.AUTOMATIC, t, False)

    latched = [offer(QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL)] * 2
    profile, note = playback_qos("tf2_msgs/msg/TFMessage", latched)
    assert (profile.reliability, profile.durability) == (ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
    assert "recorded" in note
    mixed = [offer(rel, QosDurability.VOLATILE) for rel in (QosReliability.RELIABLE, QosReliability.BEST_EFFORT)]
    assert playback_qos("dvs_msgs/msg/EventArray", mixed)[0].reliability == ReliabilityPolicy.BEST_EFFORT
    assert playback_qos("std_msgs/msg/String")[0].reliability == ReliabilityPolicy.RELIABLE
    assert playback_qos("sensor_msgs/msg/Image", [], "reliable")[0].reliability == ReliabilityPolicy.RELIABLE
    # no offers recorded (rosbags-convert): /tf_static latched as tf2 broadcasts it, /tf as any other topic
    profile, note = playback_qos("tf2_msgs/msg/TFMessage", [], "auto", "/tf_static")
    assert (profile.reliability, profile.durability) == (ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
    assert "static transforms" in note
    assert playback_qos("tf2_msgs/msg/TFMessage", [], "auto", "/tf")[0].durability == DurabilityPolicy.VOLATILE

"""Our dvs_msgs / event_camera_msgs on a real ROS 2 graph (loopback): bytes arrive intact.

One process publishes ``dvs_msgs/msg/EventArray`` and ``event_camera_msgs/msg/EventPacket``;
another receives them with ``raw=True``, as the depth node does. The serialized bytes
must arrive exactly as sent (DDS appends zeros up to a multiple of 4 bytes, which a
raw decoder must tolerate), and the ones rclpy serializes from the message object must
decode to the same message (the serializer leaves CDR alignment padding
uninitialised, so those bytes differ between processes and are compared decoded).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

rclpy_serialization = pytest.importorskip("rclpy.serialization")
dvs_msg = pytest.importorskip("dvs_msgs.msg")
ecm_msg = pytest.importorskip("event_camera_msgs.msg")

from builtin_interfaces.msg import Time  # noqa: E402 - after the skips above

PEER = Path(__file__).with_name("wire_peer.py")


def _event_array() -> object:
    msg = dvs_msg.EventArray()
    msg.header.stamp = Time(sec=1_700_000_000, nanosec=123_456_789)
    msg.header.frame_id = "davis_left"
    msg.height, msg.width = 260, 346
    coords = [(0, 0, True), (345, 259, False), (17, 3, True), (200, 100, False), (1, 258, True)]
    msg.events = [
        dvs_msg.Event(x=x, y=y, ts=Time(sec=1_700_000_000, nanosec=123_456_789 + 1000 * i), polarity=p)
        for i, (x, y, p) in enumerate(coords)
    ]
    return msg


def _event_packet() -> object:
    msg = ecm_msg.EventPacket()
    msg.header.stamp = Time(sec=42, nanosec=7)
    msg.header.frame_id = "event_camera"
    msg.height, msg.width = 720, 1280
    msg.seq = 2**40 + 3
    msg.time_base = 1_700_000_000_000_000_123
    msg.encoding = "evt3"
    msg.is_bigendian = False
    msg.events = bytes(range(251)) + b"\x00\xff\x80"  # odd length: trailing alignment matters
    return msg


@pytest.mark.ros
def test_raw_bytes_cross_a_loopback_graph_intact(ros_spawn, unique_topic, tmp_path: Path) -> None:
    messages = {"dvs_msgs/msg/EventArray": _event_array(), "event_camera_msgs/msg/EventPacket": _event_packet()}
    entries = []
    for i, (type_name, msg) in enumerate(messages.items()):
        payload = tmp_path / f"msg{i}.cdr"
        payload.write_bytes(rclpy_serialization.serialize_message(msg))
        entries.append({"type": type_name, "topic": unique_topic(f"events{i}"), "payload": str(payload)})
    manifest = tmp_path / "manifest.json"
    manifest.write_text(json.dumps(entries))

    # generous bounds: on a loaded 2-core CI machine, discovery between fresh processes can take tens of seconds
    receiver = ros_spawn([sys.executable, PEER, "receive", manifest, "--timeout", "60"])
    receiver.wait_for("^READY$", timeout=90)
    publisher = ros_spawn([sys.executable, PEER, "publish", manifest, "--timeout", "60"])
    assert receiver.wait(timeout=90) == 0, receiver.output()
    assert publisher.wait(timeout=90) == 0, publisher.output()

    for entry, msg in zip(entries, messages.values(), strict=True):
        sent = Path(entry["payload"]).read_bytes()
        as_bytes = Path(entry["payload"] + ".received.0").read_bytes()
        as_object = Path(entry["payload"] + ".received.1").read_bytes()
        # DDS pads the serialized payload with zeros to a multiple of 4 bytes
        padded = -(-len(sent) // 4) * 4
        assert as_bytes[: len(sent)] == sent, entry["type"]
        assert as_bytes[len(sent) :] == bytes(padded - len(sent)), entry["type"]
        assert len(as_object) == len(as_bytes), entry["type"]
        assert rclpy_serialization.deserialize_message(as_object, type(msg)) == msg
        assert rclpy_serialization.deserialize_message(as_bytes, type(msg)) == msg

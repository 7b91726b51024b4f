"""dvs_msgs/msg/EventArray (CDR) and ROS 1 dvs_msgs/EventArray: round trips and cross-checks."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

import msg_adapters as ma
from e2depth_ros.types import EventBatch

#: every test runs on the compiled scans and on the numpy fallback
pytestmark = pytest.mark.usefixtures("decoder_path")

ROS1_MSGS = {
    "dvs_msgs/msg/Event": "uint16 x\nuint16 y\ntime ts\nbool polarity\n",
    "dvs_msgs/msg/EventArray": "std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n",
}


@pytest.mark.parametrize("n", [0, 1, 2, 3, 257])
@pytest.mark.parametrize("frame_id", ["", "cam", "davis_left", "abcdefgh"])
def test_roundtrip_matches_rosbags(typestore, batch_of, same_events, n, frame_id):
    batch = batch_of(n, seed=n, us_resolution=False, frame_id=frame_id)
    raw = ma.encode_event_array(batch)
    got = ma.decode(ma.DVS_EVENT_ARRAY, raw)
    same_events(got, batch)
    assert got.frame_id == frame_id
    assert got.dropped == 0
    msg = typestore.deserialize_cdr(raw, ma.DVS_EVENT_ARRAY)
    assert [e.x for e in msg.events] == batch.x.tolist()
    assert [e.ts.sec * 10**9 + e.ts.nanosec for e in msg.events] == batch.t.tolist()
    assert [1 if e.polarity else -1 for e in msg.events] == batch.p.tolist()
    # rosbags' serializer writes exactly our bytes, and its big-endian output decodes the same
    assert typestore.serialize_cdr(msg, ma.DVS_EVENT_ARRAY) == raw
    big = typestore.serialize_cdr(msg, ma.DVS_EVENT_ARRAY, little_endian=False)
    same_events(ma.decode(ma.DVS_EVENT_ARRAY, big), batch)


def test_default_stamp_is_first_event_time(batch_of):
    batch = batch_of(5, seed=3, us_resolution=False)
    assert ma.decode(ma.DVS_EVENT_ARRAY, ma.encode_event_array(batch)).stamp_ns == int(batch.t[0])
    assert ma.decode(ma.DVS_EVENT_ARRAY, ma.encode_event_array(batch, stamp_ns=42)).stamp_ns == 42


def test_accepts_memoryview_and_numpy_buffers(batch_of, same_events):
    batch = batch_of(9, seed=4)
    raw = ma.encode_event_array(batch)
    same_events(ma.decode(ma.DVS_EVENT_ARRAY, memoryview(raw)), batch)
    same_events(ma.decode(ma.DVS_EVENT_ARRAY, np.frombuffer(raw, np.uint8)), batch)


def test_out_of_geometry_events_are_dropped_and_counted(batch_of):
    batch = batch_of(50, seed=5, width=346, height=260)
    small = EventBatch(batch.x, batch.y, batch.t, batch.p, 100, 80)
    got = ma.decode(ma.DVS_EVENT_ARRAY, ma.encode_event_array(small))
    keep = (batch.x < 100) & (batch.y < 80)
    assert got.dropped == int((~keep).sum()) > 0
    np.testing.assert_array_equal(got.x, batch.x[keep])
    np.testing.assert_array_equal(got.t, batch.t[keep])


def test_matches_rclpy_serialization(rclpy_types, batch_of, same_events):
    serialize_message, deserialize_message, event_array, _ = rclpy_types
    from builtin_interfaces.msg import Time
    from dvs_msgs.msg import Event

    batch = batch_of(40, seed=6, us_resolution=False)
    msg = event_array()
    msg.header.frame_id = batch.frame_id
    msg.header.stamp = Time(sec=int(batch.t[0]) // 10**9, nanosec=int(batch.t[0]) % 10**9)
    msg.width, msg.height = batch.width, batch.height
    msg.events = [
        Event(x=int(x), y=int(y), ts=Time(sec=int(t) // 10**9, nanosec=int(t) % 10**9), polarity=bool(p > 0))
        for x, y, t, p in zip(batch.x, batch.y, batch.t, batch.p, strict=True)
    ]
    raw = serialize_message(msg)
    same_events(ma.decode(ma.DVS_EVENT_ARRAY, raw), batch)
    back = deserialize_message(ma.encode_event_array(batch), event_array)
    assert [e.y for e in back.events] == batch.y.tolist()
    assert back.header.frame_id == batch.frame_id


@pytest.mark.parametrize("n", [0, 1, 77])
def test_ros1_roundtrip_matches_rosbags(batch_of, same_events, n):
    store = get_typestore(Stores.ROS1_NOETIC)
    types = {}
    for name, text in ROS1_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    batch = batch_of(n, seed=7, us_resolution=False)
    raw = ma.encode_event_array_ros1(batch, seq=9)
    same_events(ma.decode(ma.DVS_EVENT_ARRAY_ROS1, raw), batch)
    msg = store.deserialize_ros1(raw, ma.DVS_EVENT_ARRAY)
    assert msg.header.frame_id == batch.frame_id
    assert [e.ts.sec * 10**9 + e.ts.nanosec for e in msg.events] == batch.t.tolist()
    assert msg.header.seq == 9
    assert store.serialize_ros1(msg, ma.DVS_EVENT_ARRAY) == raw


def test_chunked_decoding_matches(batch_of, same_events, monkeypatch):
    """Large messages are read in chunks of events; the chunk edges must not show."""
    from msg_adapters import dvs

    batch = batch_of(50, seed=12, us_resolution=False)
    raw = ma.encode_event_array(batch)
    monkeypatch.setattr(dvs, "CHUNK_EVENTS", 3)
    same_events(ma.decode(ma.DVS_EVENT_ARRAY, raw), batch)

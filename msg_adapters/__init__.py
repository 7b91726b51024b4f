"""Decoders from raw serialized event messages to :class:`~e2depth_ros.types.EventBatch`.

``decode(type_name, raw)`` takes the bytes an rclpy ``raw=True`` subscription
or a bag reader hands over and returns numpy arrays (x u16, y u16, t int64 ns
of sensor time, p int8 ±1).  ``StreamDecoder`` keeps the per-stream state the
token formats need (``evt3`` time high/rollovers, ``libcaer_cmp`` current x);
use one per topic.  One module per wire format; encoders for tests and bags.
"""

from __future__ import annotations

import numpy as np

from e2depth_ros.errors import DecodeError
from e2depth_ros.types import EventBatch
from msg_adapters.dvs import decode_event_array, encode_event_array
from msg_adapters.event_packet import (
    DECODERS,
    ENCODERS,
    encode_event_packet,
    read_packet,
    unknown_encoding,
)
from msg_adapters.geometry import make_batch
from msg_adapters.payload import PayloadDecoderBase
from msg_adapters.ros1_dvs import decode_event_array_ros1, encode_event_array_ros1

__all__ = [
    "DECODERS",
    "DVS_EVENT_ARRAY",
    "DVS_EVENT_ARRAY_ROS1",
    "ENCODERS",
    "EVENT_PACKET",
    "TYPE_NAMES",
    "StreamDecoder",
    "decode",
    "encode_event_array",
    "encode_event_array_ros1",
    "encode_event_packet",
]

DVS_EVENT_ARRAY = "dvs_msgs/msg/EventArray"
EVENT_PACKET = "event_camera_msgs/msg/EventPacket"
DVS_EVENT_ARRAY_ROS1 = "dvs_msgs/EventArray"
TYPE_NAMES = (DVS_EVENT_ARRAY, EVENT_PACKET, DVS_EVENT_ARRAY_ROS1)


class StreamDecoder:
    """Decodes the messages of one topic in order, keeping per-(encoding, width, height) decoder state.

    ``seq_gaps`` counts EventPackets whose ``seq`` did not follow the previous
    one (lost messages; a stateful evt3 stream may then mis-decode until the
    next time words).  Call :meth:`reset` when the stream restarts (bag loop).
    """

    def __init__(self, type_name: str) -> None:
        if type_name not in TYPE_NAMES:
            msg = f"unknown event message type {type_name!r} (known: {', '.join(TYPE_NAMES)})"
            raise DecodeError(msg)
        self.type_name = type_name
        self._decoders: dict[tuple[str, int, int], PayloadDecoderBase] = {}
        self._last_seq: int | None = None
        self.seq_gaps = 0

    def reset(self) -> None:
        """Forget all decoder state (the next packet is decoded as the start of a stream)."""
        self._decoders.clear()
        self._last_seq = None

    def decode(self, raw: bytes | memoryview | np.ndarray) -> EventBatch:
        """One message -> EventBatch; raises DecodeError on malformed input (state is then unchanged)."""
        if self.type_name == DVS_EVENT_ARRAY:
            return decode_event_array(raw)
        if self.type_name == DVS_EVENT_ARRAY_ROS1:
            return decode_event_array_ros1(raw)
        packet = read_packet(raw)
        cls = DECODERS.get(packet.encoding)
        if cls is None:
            raise unknown_encoding(packet.encoding)
        key = (packet.encoding, packet.width, packet.height)
        decoder = self._decoders.get(key)
        if decoder is None:
            decoder = self._decoders[key] = cls()
        x, y, t, p = decoder.decode(packet.payload, packet.time_base, packet.is_bigendian)
        if self._last_seq is not None and packet.seq != self._last_seq + 1:
            self.seq_gaps += 1
        self._last_seq = packet.seq
        return make_batch(x, y, t, p, packet.width, packet.height, packet.frame_id, packet.stamp_ns)


def decode(type_name: str, raw: bytes | memoryview | np.ndarray) -> EventBatch:
    """Decode one message with fresh decoder state (use :class:`StreamDecoder` for evt3 streams)."""
    return StreamDecoder(type_name).decode(raw)

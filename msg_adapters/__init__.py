"""Decoders from raw serialized event messages to :class:`~e2depth_ros.types.EventBatch`.

``decode(type_name, raw)`` takes the bytes an rclpy ``raw=True`` subscription
or a bag reader hands over and returns numpy arrays (x u16, y u16, t int64 ns
of sensor time, p int8 ±1).  ``StreamDecoder`` keeps the per-stream state the
token formats need (``evt3`` time high/rollovers, ``libcaer_cmp`` current x);
use one per topic.  One module per wire format; encoders for tests and bags.

The hot loops are numba-compiled scans (:mod:`msg_adapters.kernels`), made
ready by :func:`warmup`, which every ``StreamDecoder`` runs on construction;
without numba the numpy decoders run (:mod:`msg_adapters.backend`).
"""

from __future__ import annotations

import numpy as np

from e2depth_ros.errors import DecodeError
from e2depth_ros.types import EventBatch
from msg_adapters import backend
from msg_adapters.backend import warmup
from msg_adapters.dvs import DvsLayout, decode_event_array, encode_event_array
from msg_adapters.event_packet import (
    DECODERS,
    ENCODERS,
    PacketLayout,
    encode_event_packet,
    envelope,
    unknown_encoding,
)
from msg_adapters.geometry import new_batch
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
    "warmup",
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
    Construction compiles or loads the scans for ``type_name`` (:func:`warmup`),
    so no message ever waits for the JIT; build decoders before subscribing.
    """

    def __init__(self, type_name: str, *, block_events: int | None = None) -> None:
        """``block_events``: events per output block of the compiled path (default ``backend.ARENA_EVENTS``;
        0 allocates each message's arrays exactly, as the one-off :func:`decode` does)."""
        if type_name not in TYPE_NAMES:
            msg = f"unknown event message type {type_name!r} (known: {', '.join(TYPE_NAMES)})"
            raise DecodeError(msg)
        warmup((type_name,))
        self.type_name = type_name
        self._decoders: dict[tuple[str, int, int], PayloadDecoderBase] = {}
        #: (encoding, width, height, decoder) of the last EventPacket: a stream rarely changes them
        self._last: tuple[str, int, int, PayloadDecoderBase | None] = ("", -1, -1, None)
        self._next_seq: int | None = None  # the seq that follows the last message's
        self.seq_gaps = 0
        self._block_events = block_events
        self._arena = backend.Arena(block_events) if type_name == DVS_EVENT_ARRAY else None
        self._layout: DvsLayout | PacketLayout | None = None
        self._compiled = backend.enabled()  # decided now, for the payload decoders made at first messages too
        self._dvs_scan = backend.scan("dvs") if type_name == DVS_EVENT_ARRAY and self._compiled else None

    def reset(self) -> None:
        """Forget all decoder state (the next packet is decoded as the start of a stream).

        The per-encoding decoders are reset, not dropped, so their output blocks are kept.
        """
        for decoder in self._decoders.values():
            decoder.reset()
        self._next_seq = None

    def decode(self, raw: bytes | memoryview | np.ndarray) -> EventBatch:
        """One message -> EventBatch; raises DecodeError on malformed input (state is then unchanged).

        The EventPacket path is written out in this one method: at driver rates
        (about 1 kHz per stream, often of a few events) the Python calls around
        the compiled scan are most of a message's cost.
        """
        if self.type_name != EVENT_PACKET:
            if self.type_name == DVS_EVENT_ARRAY:
                return decode_event_array(raw, self._dvs_scan, self._arena, self._learnt(raw, DvsLayout))
            return decode_event_array_ros1(raw)
        layout = self._layout
        env = layout.read(raw) if layout is not None and type(raw) is bytes else None
        if env is None:
            env = self._learnt(raw, PacketLayout) or envelope(raw)
        stamp_ns, frame_id, width, height, seq, time_base, encoding, big, buf, start, n = env
        last_encoding, last_width, last_height, decoder = self._last
        if encoding != last_encoding or width != last_width or height != last_height:
            decoder = self._decoders.get((encoding, width, height))
            if decoder is None:
                decoder = self._new_decoder(encoding, width, height)
            self._last = encoding, width, height, decoder
        x, y, t, p, dropped = decoder.decode_events(buf, start, n, time_base, big, width, height)
        if seq != self._next_seq and self._next_seq is not None:
            self.seq_gaps += 1
        self._next_seq = seq + 1
        return new_batch(x, y, t, p, width, height, frame_id, stamp_ns, dropped)

    def _learnt(self, raw: bytes | memoryview | np.ndarray, kind: type[DvsLayout | PacketLayout]) -> tuple | None:
        """The header through the stream's layout, learnt again when the strings change; None for the slow path.

        Only ``bytes`` (what rclpy and the bag readers hand over) take this path.
        """
        if type(raw) is not bytes:
            return None
        layout = self._layout
        head = None if layout is None else layout.read(raw)
        if head is None:
            layout = self._layout = kind.learn(raw)
            head = None if layout is None else layout.read(raw)
        return head

    def _new_decoder(self, encoding: str, width: int, height: int) -> PayloadDecoderBase:
        cls = DECODERS.get(encoding)
        if cls is None:
            raise unknown_encoding(encoding)
        decoder = self._decoders[encoding, width, height] = cls(self._compiled, self._block_events)
        return decoder


def decode(type_name: str, raw: bytes | memoryview | np.ndarray) -> EventBatch:
    """Decode one message with fresh decoder state (use :class:`StreamDecoder` for evt3 streams)."""
    return StreamDecoder(type_name, block_events=0).decode(raw)

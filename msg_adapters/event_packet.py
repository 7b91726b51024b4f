"""``event_camera_msgs/msg/EventPacket`` envelope (CDR) and the per-encoding payload codecs.

Envelope: header, ``height u32, width u32``, (align 8) ``seq u64, time_base
u64``, ``encoding`` string, ``is_bigendian`` u8, ``events`` as u32 length plus
bytes.  ``is_bigendian`` describes the byte order of the multi-byte words
*inside* ``events`` (the driver copies host-order words); the envelope's own
byte order comes from the CDR encapsulation header.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from e2depth_ros.errors import DecodeError
from e2depth_ros.types import EventBatch
from msg_adapters.cdr import CdrReader, CdrWriter
from msg_adapters.evt3 import Evt3Decoder, encode_evt3
from msg_adapters.libcaer import LibcaerDecoder, encode_libcaer
from msg_adapters.libcaer_cmp import LibcaerCmpDecoder, encode_libcaer_cmp
from msg_adapters.mono import MonoDecoder, encode_mono
from msg_adapters.payload import PayloadDecoderBase

__all__ = [
    "DECODERS",
    "ENCODERS",
    "MAX_TRAILING_BYTES",
    "TYPE_NAME",
    "Packet",
    "encode_event_packet",
    "read_packet",
    "write_packet",
]

TYPE_NAME = "event_camera_msgs/msg/EventPacket"
MAX_TRAILING_BYTES = 7


PayloadEncoder = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, bool], bytes]

#: encoding -> decoder class (one instance per stream and geometry)
DECODERS: dict[str, type[PayloadDecoderBase]] = {
    "evt3": Evt3Decoder,
    "libcaer_cmp": LibcaerCmpDecoder,
    "libcaer": LibcaerDecoder,
    "mono": MonoDecoder,
}
#: encoding -> payload encoder ``(x, y, t, p, time_base, big_endian) -> bytes``
ENCODERS: dict[str, PayloadEncoder] = {
    "evt3": encode_evt3,
    "libcaer_cmp": encode_libcaer_cmp,
    "libcaer": encode_libcaer,
    "mono": encode_mono,
}


@dataclass(frozen=True, slots=True)
class Packet:
    """The envelope fields of one EventPacket; ``payload`` is a zero-copy uint8 view."""

    stamp_ns: int
    frame_id: str
    width: int
    height: int
    seq: int
    time_base: int
    encoding: str
    is_bigendian: bool
    payload: np.ndarray


#: event times are int64 ns: a larger time_base (plus a packet's offsets) would wrap to negative times
MAX_TIME_BASE_NS = 2**62


def read_packet(raw: bytes | memoryview | np.ndarray) -> Packet:
    """Parse the envelope of one serialized EventPacket (bounds-checked, no payload copy)."""
    reader = CdrReader(raw, TYPE_NAME)
    stamp_ns, frame_id = reader.header()
    height, width = reader.scalars("II", ("height", "width"))
    seq, time_base = reader.scalars("QQ", ("seq", "time_base"))
    if time_base > MAX_TIME_BASE_NS:
        msg = f"{TYPE_NAME}: time_base {time_base} ns is beyond int64 event time (max {MAX_TIME_BASE_NS})"
        raise DecodeError(msg)
    encoding = reader.string("encoding")
    is_bigendian = reader.u8("is_bigendian") != 0
    n = reader.sequence_length("events", 1)
    payload = reader.buf[reader.pos : reader.pos + n]
    trailing = reader.remaining - n
    if trailing > MAX_TRAILING_BYTES:
        msg = f"{TYPE_NAME}: {trailing} bytes left after the {n}-byte events (wrong length or lying count)"
        raise DecodeError(msg)
    return Packet(stamp_ns, frame_id, width, height, seq, time_base, encoding, is_bigendian, payload)


def unknown_encoding(encoding: str) -> DecodeError:
    msg = f"{TYPE_NAME}: unknown encoding {encoding!r} (known: {', '.join(sorted(DECODERS))})"
    return DecodeError(msg)


def encode_event_packet(
    batch: EventBatch,
    encoding: str,
    *,
    frame_id: str | None = None,
    stamp_ns: int | None = None,
    seq: int = 0,
    time_base: int | None = None,
    big_endian: bool = False,
) -> bytes:
    """Serialize ``batch`` as a little-endian CDR EventPacket with the given payload ``encoding``.

    ``time_base`` defaults to 0 for ``evt3`` (as metavision_driver) and to the
    first event time otherwise (as libcaer_driver); ``stamp_ns`` defaults to the
    first event time; ``big_endian`` writes the payload words big-endian and sets
    ``is_bigendian``.  Raises ValueError for events the format cannot represent.
    """
    if encoding not in ENCODERS:
        raise unknown_encoding(encoding)
    first = int(batch.t[0]) if len(batch) else batch.stamp_ns
    if time_base is None:
        time_base = 0 if encoding == "evt3" else max(first, 0)
    if stamp_ns is None:
        stamp_ns = first
    payload = ENCODERS[encoding](batch.x, batch.y, batch.t, batch.p, time_base, big_endian)
    frame_id = batch.frame_id if frame_id is None else frame_id
    return write_packet(payload, encoding, batch.width, batch.height, frame_id, stamp_ns, seq, time_base, big_endian)


def write_packet(
    payload: bytes,
    encoding: str,
    width: int,
    height: int,
    frame_id: str = "",
    stamp_ns: int = 0,
    seq: int = 0,
    time_base: int = 0,
    is_bigendian: bool = False,
) -> bytes:
    """A little-endian CDR EventPacket around an already encoded ``payload`` (any bytes, for tests too)."""
    writer = CdrWriter()
    writer.header(stamp_ns, frame_id)
    writer.u32(height)
    writer.u32(width)
    writer.u64(seq)
    writer.u64(time_base)
    writer.string(encoding)
    writer.u8(1 if is_bigendian else 0)
    writer.u32(len(payload))
    writer.raw(payload)
    return writer.getvalue()

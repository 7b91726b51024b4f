"""``event_camera_msgs/msg/EventPacket`` envelope (CDR) and the per-encoding payload codecs.

Envelope: header, ``height u32, width u32``, (align 8) ``seq u64, time_base
u64``, ``encoding`` string, ``is_bigendian`` u8, ``events`` as u32 length plus
bytes.  ``is_bigendian`` describes the byte order of the multi-byte words
*inside* ``events`` (the driver copies host-order words); the envelope's own
byte order comes from the CDR encapsulation header.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from e2depth_ros.errors import DecodeError
from e2depth_ros.types import EventBatch
from msg_adapters.cdr import (
    CDR_LE,
    ENCAPSULATION_SIZE,
    NS_PER_S,
    CdrReader,
    CdrWriter,
    Layout,
    as_buffer,
    fast_header,
    layout_prefix,
)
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
    "PacketLayout",
    "checked_envelope",
    "encode_event_packet",
    "envelope",
    "fast_envelope",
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

#: (stamp_ns, frame_id, width, height, seq, time_base, encoding, is_bigendian, buf, payload start, payload bytes)
Envelope = tuple[int, str, int, int, int, int, str, bool, "bytes | np.ndarray", int, int]

#: height, width, (pad to 8), seq, time_base, encoding length: one unpack, by the pad before seq
_LE_FIELDS = {0: struct.Struct("<IIQQI"), 4: struct.Struct("<II4xQQI")}
_LE_U32 = struct.Struct("<I")


def envelope(raw: bytes | memoryview | np.ndarray) -> Envelope:
    """The envelope fields of one serialized EventPacket and where its payload lies in ``buf``.

    ``buf`` is ``raw`` itself when it is ``bytes`` (the compiled scans read
    bytes directly), else its uint8 view.  A little-endian message takes a
    fast path of four unpacks; anything unusual goes through :class:`CdrReader`,
    which raises the exact DecodeError.
    """
    buf = raw if type(raw) is bytes else as_buffer(raw)
    fast = fast_envelope(buf)
    return fast if fast is not None else checked_envelope(buf)


def fast_envelope(buf: bytes | np.ndarray) -> Envelope | None:
    """The envelope of a plain little-endian message, or None (see :func:`~msg_adapters.cdr.fast_header`)."""
    found = _fast_fields(buf)
    return None if found is None else found[0]


def _fast_fields(buf: bytes | np.ndarray) -> tuple[Envelope, int, int, int] | None:
    """(envelope, end of frame_id, offset of the encoding's u32 length, offset of is_bigendian), or None."""
    head = fast_header(buf)
    if head is None:
        return None
    stamp_ns, frame_id, frame_id_end = head
    pos = frame_id_end + (-frame_id_end & 3)  # align 4 (offsets are relative to byte 4, itself 4-aligned)
    fields = _LE_FIELDS[(pos - ENCAPSULATION_SIZE) & 4]
    size = len(buf)
    if pos + fields.size > size:
        return None
    height, width, seq, time_base, length = fields.unpack_from(buf, pos)
    pos += fields.size
    end = pos + length  # encoding bytes, NUL included; then is_bigendian u8; align 4; the u32 events length
    at = (end + 4) & ~3
    if length == 0 or time_base > MAX_TIME_BASE_NS or at + 4 > size or buf[end - 1] != 0:
        return None
    encoding = bytes(buf[pos : end - 1]).decode("utf-8", errors="replace")
    (n,) = _LE_U32.unpack_from(buf, at)
    start = at + 4
    if not 0 <= size - start - n <= MAX_TRAILING_BYTES:
        return None
    envelope = stamp_ns, frame_id, width, height, seq, time_base, encoding, bool(buf[end]), buf, start, n
    return envelope, frame_id_end, pos - 4, end


class PacketLayout(Layout):
    """A stream's EventPacket envelope layout (see :class:`~msg_adapters.cdr.Layout`): one unpack per message.

    :meth:`read` is the per-message path of every EventPacket stream, so it
    does the string checks, the unpack and the field checks in one call.
    """

    __slots__ = ("_encoding_at", "_encoding_bytes", "_frame_id_at", "_frame_id_bytes", "encoding", "frame_id", "start")

    def __init__(self, raw: bytes, envelope: Envelope, frame_id_end: int, encoding_at: int, flag_at: int) -> None:
        _, self.frame_id, *_, self.encoding, _, _, self.start, _ = envelope
        frame_id, fmt, height_at = layout_prefix(frame_id_end)
        seq_pad = (height_at - ENCAPSULATION_SIZE) & 4  # as in _LE_FIELDS
        fmt += f"II{seq_pad}xQQ{flag_at - encoding_at}xB{self.start - 4 - flag_at - 1}xI"  # encoding skipped
        self._learn(raw, (frame_id, (encoding_at, flag_at)), fmt, self.start)
        (self._frame_id_at, self._frame_id_bytes), (self._encoding_at, self._encoding_bytes) = self._strings

    find = staticmethod(_fast_fields)

    def read(self, raw: bytes) -> Envelope | None:
        """The envelope of ``raw`` when it has this layout and is the plain case, else None."""
        size = len(raw)
        start = self.start
        if (
            size < start
            or not raw.startswith(self._frame_id_bytes, self._frame_id_at)
            or not raw.startswith(self._encoding_bytes, self._encoding_at)
        ):
            return None
        b0, b1, sec, nsec, height, width, seq, time_base, big, n = self._struct.unpack_from(raw)
        if b0 or b1 != CDR_LE or time_base > MAX_TIME_BASE_NS or not 0 <= size - start - n <= MAX_TRAILING_BYTES:
            return None
        stamp_ns = sec * NS_PER_S + nsec
        return stamp_ns, self.frame_id, width, height, seq, time_base, self.encoding, big != 0, raw, start, n


def checked_envelope(buf: bytes | np.ndarray) -> Envelope:
    """The envelope read field by field with bounds checks: every failure names its field and byte."""
    reader = CdrReader(buf, TYPE_NAME)
    stamp_ns, frame_id = reader.header()
    height, width = reader.scalars("II", ("height", "width"))
    seq, time_base = reader.scalars("QQ", ("seq", "time_base"))
    if time_base > MAX_TIME_BASE_NS:
        msg = f"{TYPE_NAME}: time_base {time_base} ns is beyond int64 event time (max {MAX_TIME_BASE_NS})"
        raise DecodeError(msg)
    encoding = reader.string("encoding")
    is_bigendian = reader.u8("is_bigendian") != 0
    n = reader.sequence_length("events", 1)
    trailing = reader.remaining - n
    if trailing > MAX_TRAILING_BYTES:
        msg = f"{TYPE_NAME}: {trailing} bytes left after the {n}-byte events (wrong length or lying count)"
        raise DecodeError(msg)
    return stamp_ns, frame_id, width, height, seq, time_base, encoding, is_bigendian, buf, reader.pos, n


def read_packet(raw: bytes | memoryview | np.ndarray) -> Packet:
    """Parse the envelope of one serialized EventPacket (bounds-checked, no payload copy)."""
    *fields, buf, start, n = envelope(raw)
    return Packet(*fields, payload=as_buffer(buf)[start : start + n])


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

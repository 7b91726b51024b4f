"""``dvs_msgs/msg/EventArray`` (ROS 2 CDR): vectorised decoder and encoder.

Layout after the header (offsets relative to the 4-aligned start of the
events): event 0 is ``x u16, y u16, ts.sec i32, ts.nanosec u32, polarity u8``
at offsets 0, 2, 4, 8, 12 (14 bytes with its trailing pad); every later event
``k >= 1`` starts at ``14 + 16 (k - 1)`` and carries 2 pad bytes after ``y``
because ``ts.sec`` aligns to 4, so its fields sit at 0, 2, 6, 10, 14.  The last
event has no trailing pad, so N events take ``13 + 16 (N - 1)`` bytes.  Event 0
is read on its own and events 1..N-1 through strided views of the buffer,
which needs no padding copy and never reads past the last byte.
"""

from __future__ import annotations

import struct

import numpy as np

from e2depth_ros.errors import DecodeError
from e2depth_ros.types import EventBatch
from msg_adapters import backend
from msg_adapters.backend import Arena
from msg_adapters.cdr import CDR_LE, NS_PER_S, CdrReader, CdrWriter, Layout, as_buffer, fast_header, layout_prefix
from msg_adapters.geometry import make_batch, new_batch

__all__ = [
    "FIRST_EVENT_OFFSETS",
    "FIRST_EVENT_SIZE",
    "LAST_EVENT_SIZE",
    "MAX_TRAILING_BYTES",
    "TYPE_NAME",
    "DvsLayout",
    "decode_event_array",
    "encode_event_array",
]

TYPE_NAME = "dvs_msgs/msg/EventArray"
#: field -> byte offset inside event 0 (no pad before ts.sec)
FIRST_EVENT_OFFSETS = {"x": 0, "y": 2, "sec": 4, "nsec": 8, "polarity": 12}
#: field -> byte offset inside events 1..N-1 (2 pad bytes after y)
LATER_EVENT_OFFSETS = {"x": 0, "y": 2, "sec": 6, "nsec": 10, "polarity": 14}
FIRST_EVENT_SIZE = 14  # including the 1 pad byte that aligns event 1's x
LATER_EVENT_STRIDE = 16
LAST_EVENT_SIZE = 15  # a later event without its trailing pad byte
#: serializers may pad the whole message to an 8-byte multiple; more than this is a lying count
MAX_TRAILING_BYTES = 7
CHUNK_EVENTS = 1 << 15  # 512 KiB of message per step
_FIELD_TYPES = {"x": "u2", "y": "u2", "sec": "i4", "nsec": "u4", "polarity": "u1"}


def events_nbytes(n: int) -> int:
    """Bytes taken by ``n`` serialized events (no trailing pad after the last one)."""
    return 0 if n == 0 else 13 + LATER_EVENT_STRIDE * (n - 1)


def _field(buf: np.ndarray, order: str, name: str, offset: int, count: int, stride: int) -> np.ndarray:
    dtype = np.dtype(order + _FIELD_TYPES[name])
    return np.ndarray((count,), dtype=dtype, buffer=buf, offset=offset, strides=(stride,))


def _later_dtype(order: str) -> np.dtype:
    """One later event as a record; itemsize 15 (no trailing pad) so the last event ends the buffer exactly."""
    fields = {k: (order + _FIELD_TYPES[k], off) for k, off in LATER_EVENT_OFFSETS.items()}
    return np.dtype(
        {
            "names": list(fields),
            "formats": [f for f, _ in fields.values()],
            "offsets": [o for _, o in fields.values()],
            "itemsize": LAST_EVENT_SIZE,
        }
    )


#: per byte order: the record dtype of events 1..N-1 and the struct of event 0 (built once, not per message)
_LATER_DTYPES = {order: _later_dtype(order) for order in "<>"}
_FIRST_STRUCTS = {order: struct.Struct(order + "HHiIB") for order in "<>"}  # FIRST_EVENT_OFFSETS, unpadded


def decode_fields(
    buf: np.ndarray, order: str, start: int, n: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x u16, y u16, t i64 ns, p i8 ±1) of ``n`` CDR events starting at absolute byte ``start``."""
    x = np.empty(n, np.uint16)
    y = np.empty(n, np.uint16)
    t = np.empty(n, np.int64)
    on = np.empty(n, bool)
    x0, y0, sec0, nsec0, pol0 = _FIRST_STRUCTS[order].unpack_from(buf, start)
    x[0], y[0], t[0], on[0] = x0, y0, sec0 * NS_PER_S + nsec0, pol0 != 0
    if n > 1:
        events = np.ndarray(
            (n - 1,), _LATER_DTYPES[order], buffer=buf, offset=start + FIRST_EVENT_SIZE, strides=(LATER_EVENT_STRIDE,)
        )
        ex, ey, sec, nsec, pol = (events[k] for k in LATER_EVENT_OFFSETS)
        # chunked so that the five strided passes over each part of the buffer hit the cache
        for lo in range(0, n - 1, CHUNK_EVENTS):
            hi = min(lo + CHUNK_EVENTS, n - 1)
            x[1 + lo : 1 + hi] = ex[lo:hi]
            y[1 + lo : 1 + hi] = ey[lo:hi]
            np.not_equal(pol[lo:hi], 0, out=on[1 + lo : 1 + hi])
            rest = t[1 + lo : 1 + hi]
            np.multiply(sec[lo:hi], np.int64(NS_PER_S), out=rest)
            np.add(rest, nsec[lo:hi], out=rest)
    p = on.view(np.int8)
    p <<= 1
    p -= 1
    return x, y, t, p


_LE_COUNTS = struct.Struct("<III")  # height, width, events count
#: ``scan`` argument of :func:`decode_event_array` meaning "the compiled scan when numba runs, else numpy"
AUTO = "auto"


#: (stamp_ns, frame_id, height, width, events count, events start) of a message header
Head = tuple[int, str, int, int, int, int]


def decode_event_array(
    raw: bytes | memoryview | np.ndarray,
    scan: backend.Scan | str | None = AUTO,
    arena: Arena | None = None,
    head: Head | None = None,
) -> EventBatch:
    """Decode one serialized ``dvs_msgs/msg/EventArray`` (with its 4-byte encapsulation header).

    Event times are ``ts.sec * 1e9 + ts.nanosec`` in int64 ns; polarity
    ``true`` -> +1, ``false`` -> -1.  Raises DecodeError on truncation, a lying
    event count or more than :data:`MAX_TRAILING_BYTES` unexplained trailing bytes.
    ``scan``, ``arena`` and ``head`` come from a :class:`~msg_adapters.StreamDecoder`:
    the compiled scan (None: numpy), the output block and the header read
    through the stream's :class:`DvsLayout`.  Little-endian messages take a
    fast header path and the compiled scan, big-endian ones numpy.
    """
    buf = raw if type(raw) is bytes else as_buffer(raw)
    if head is None:
        head = _fast_head(buf)
    if head is None:
        reader = CdrReader(buf, TYPE_NAME)
        stamp_ns, frame_id = reader.header()
        height, width, n = reader.scalars("III", ("height", "width", "events count"))
        _check_length(n, reader.remaining)
        start, little = reader.pos, reader.little
    else:
        stamp_ns, frame_id, height, width, n, start = head
        little = True
    if scan == AUTO:
        scan = backend.scan("dvs")
    if n and little and scan is not None:
        arena = Arena(block=0) if arena is None else arena
        x, y, t, p, dropped = backend.run_scan(scan, arena, arena.state, buf, start, n, 0, width, height)
        return new_batch(x, y, t, p, width, height, frame_id, stamp_ns, dropped)
    if n == 0:
        return EventBatch.empty(width, height, frame_id, stamp_ns)
    x, y, t, p = decode_fields(as_buffer(buf), "<" if little else ">", start, n)
    return make_batch(x, y, t, p, width, height, frame_id, stamp_ns)


def _fast_head(buf: bytes | np.ndarray) -> Head | None:
    """The header of a plain little-endian message, or None (see :func:`~msg_adapters.cdr.fast_header`)."""
    found = _fast_head_at(buf)
    return None if found is None else found[0]


def _fast_head_at(buf: bytes | np.ndarray) -> tuple[Head, int] | None:
    """(header, end of frame_id) of a plain little-endian message, or None."""
    head = fast_header(buf)
    if head is None:
        return None
    stamp_ns, frame_id, frame_id_end = head
    pos = frame_id_end + (-frame_id_end & 3)
    if pos + _LE_COUNTS.size > len(buf):
        return None
    height, width, n = _LE_COUNTS.unpack_from(buf, pos)
    start = pos + _LE_COUNTS.size
    if not 0 <= len(buf) - start - events_nbytes(n) <= MAX_TRAILING_BYTES:
        return None
    return (stamp_ns, frame_id, height, width, n, start), frame_id_end


def _check_length(n: int, remaining: int) -> None:
    """Raise unless ``n`` events fill ``remaining`` bytes up to at most MAX_TRAILING_BYTES of padding."""
    need = events_nbytes(n)
    if need > remaining:
        msg = (
            f"{TYPE_NAME}: events count {n} needs {need} bytes, only {remaining} left (truncated buffer or lying count)"
        )
        raise DecodeError(msg)
    trailing = remaining - need
    if trailing > MAX_TRAILING_BYTES:
        msg = f"{TYPE_NAME}: {trailing} bytes left after {n} events (wrong length or lying count)"
        raise DecodeError(msg)


class DvsLayout(Layout):
    """A stream's EventArray header layout (see :class:`~msg_adapters.cdr.Layout`): one unpack per message."""

    __slots__ = ("frame_id", "start")

    def __init__(self, raw: bytes, head: Head, frame_id_end: int) -> None:
        _, self.frame_id, _, _, _, self.start = head
        frame_id, fmt, _ = layout_prefix(frame_id_end)
        self._learn(raw, (frame_id,), fmt + "III", self.start)

    find = staticmethod(_fast_head_at)

    def header(self, fields: tuple, raw: bytes) -> Head | None:
        b0, b1, sec, nsec, height, width, n = fields
        start = self.start
        if b0 or b1 != CDR_LE or not 0 <= len(raw) - start - events_nbytes(n) <= MAX_TRAILING_BYTES:
            return None
        return sec * NS_PER_S + nsec, self.frame_id, height, width, n, start


def encode_fields(x: np.ndarray, y: np.ndarray, t: np.ndarray, p: np.ndarray) -> bytes:
    """The CDR bytes of the events sequence body (little endian, starting 4-aligned)."""
    n = int(t.shape[0])
    if n == 0:
        return b""
    sec, nsec = np.divmod(np.asarray(t, np.int64), NS_PER_S)
    if sec.min() < -(2**31) or sec.max() >= 2**31:
        msg = "event times do not fit builtin_interfaces/Time (int32 seconds)"
        raise ValueError(msg)
    out = np.zeros(FIRST_EVENT_SIZE + LATER_EVENT_STRIDE * (n - 1), np.uint8)
    cols = {"x": x, "y": y, "sec": sec, "nsec": nsec, "polarity": np.asarray(p) > 0}
    first = {k: _field(out, "<", k, off, 1, 1) for k, off in FIRST_EVENT_OFFSETS.items()}
    for k, view in first.items():
        view[0] = cols[k][0]
    if n > 1:
        for k, off in LATER_EVENT_OFFSETS.items():
            _field(out, "<", k, FIRST_EVENT_SIZE + off, n - 1, LATER_EVENT_STRIDE)[:] = cols[k][1:]
    return out[: events_nbytes(n)].tobytes()


def encode_event_array(batch: EventBatch, *, frame_id: str | None = None, stamp_ns: int | None = None) -> bytes:
    """Serialize ``batch`` as a little-endian CDR ``dvs_msgs/msg/EventArray``.

    ``frame_id`` defaults to the batch's; ``stamp_ns`` defaults to the first
    event time (what the rpg_dvs_ros driver writes), or the batch stamp when empty.
    """
    if stamp_ns is None:
        stamp_ns = int(batch.t[0]) if len(batch) else batch.stamp_ns
    writer = CdrWriter()
    writer.header(stamp_ns, batch.frame_id if frame_id is None else frame_id)
    writer.u32(batch.height)
    writer.u32(batch.width)
    writer.u32(len(batch))
    writer.raw(encode_fields(batch.x, batch.y, batch.t, batch.p))
    return writer.getvalue()

"""ROS 1 ``dvs_msgs/EventArray`` (unconverted MVSEC bags): packed, little endian, no alignment.

ROS 1 serialization has no encapsulation header and no padding: the header is
``seq u32, stamp.sec u32, stamp.nsec u32, frame_id (u32 length + bytes, no NUL)``,
then ``height u32, width u32``, a u32 event count and 13 bytes per event
(``x u16, y u16, ts.sec u32, ts.nsec u32, polarity u8``), so one structured
dtype views all events.
"""

from __future__ import annotations

import struct

import numpy as np

from e2depth_ros.errors import DecodeError
from e2depth_ros.types import EventBatch
from msg_adapters.cdr import NS_PER_S, as_buffer
from msg_adapters.geometry import make_batch

__all__ = ["EVENT_DTYPE", "TYPE_NAME", "decode_event_array_ros1", "encode_event_array_ros1"]

TYPE_NAME = "dvs_msgs/EventArray"
EVENT_DTYPE = np.dtype(
    [("x", "<u2"), ("y", "<u2"), ("sec", "<u4"), ("nsec", "<u4"), ("polarity", "u1")]
)  # 13 bytes, packed


class _Ros1Reader:
    def __init__(self, buf: np.ndarray) -> None:
        self.buf = buf
        self.pos = 0
        self.size = int(buf.shape[0])

    def need(self, n: int, field: str) -> None:
        if self.pos + n > self.size:
            msg = (
                f"{TYPE_NAME} (ROS 1): truncated at byte {self.pos} reading {field}: "
                f"needs {n} bytes, {self.size - self.pos} left of {self.size}"
            )
            raise DecodeError(msg)

    def u32(self, field: str) -> int:
        self.need(4, field)
        (value,) = struct.unpack_from("<I", self.buf, self.pos)
        self.pos += 4
        return value


def decode_event_array_ros1(raw: bytes | memoryview | np.ndarray) -> EventBatch:
    """Decode one ROS 1 serialized ``dvs_msgs/EventArray`` (the bag record data, no length prefix)."""
    reader = _Ros1Reader(as_buffer(raw))
    reader.u32("header.seq")
    sec = reader.u32("header.stamp.sec")
    nsec = reader.u32("header.stamp.nsec")
    length = reader.u32("header.frame_id length")
    reader.need(length, "header.frame_id")
    frame_id = bytes(reader.buf[reader.pos : reader.pos + length]).decode("utf-8", errors="replace")
    reader.pos += length
    height = reader.u32("height")
    width = reader.u32("width")
    n = reader.u32("events count")
    need = n * EVENT_DTYPE.itemsize
    left = reader.size - reader.pos
    if need != left:
        msg = (
            f"{TYPE_NAME} (ROS 1): events count {n} needs {need} bytes but {left} remain (wrong length or lying count)"
        )
        raise DecodeError(msg)
    stamp_ns = sec * NS_PER_S + nsec
    if n == 0:
        return EventBatch.empty(width, height, frame_id, stamp_ns)
    ev = np.ndarray((n,), dtype=EVENT_DTYPE, buffer=reader.buf, offset=reader.pos)
    t = ev["sec"].astype(np.int64)
    t *= NS_PER_S
    t += ev["nsec"]
    p = np.not_equal(ev["polarity"], 0).view(np.int8)
    p <<= 1
    p -= 1
    return make_batch(ev["x"].copy(), ev["y"].copy(), t, p, width, height, frame_id, stamp_ns)


def encode_event_array_ros1(
    batch: EventBatch, *, frame_id: str | None = None, stamp_ns: int | None = None, seq: int = 0
) -> bytes:
    """Serialize ``batch`` as ROS 1 ``dvs_msgs/EventArray`` (stamp defaults to the first event time)."""
    if stamp_ns is None:
        stamp_ns = int(batch.t[0]) if len(batch) else batch.stamp_ns
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    t = np.asarray(batch.t, np.int64)
    if (len(batch) and (t.min() < 0 or t.max() >= 2**32 * NS_PER_S)) or not 0 <= sec < 2**32:
        msg = "ROS 1 time is unsigned 32-bit seconds: event times or stamp out of range"
        raise ValueError(msg)
    name = (batch.frame_id if frame_id is None else frame_id).encode("utf-8")
    head = (
        struct.pack("<IIII", seq, sec, nsec, len(name))
        + name
        + struct.pack("<III", batch.height, batch.width, len(batch))
    )
    ev = np.empty(len(batch), EVENT_DTYPE)
    ev["x"], ev["y"] = batch.x, batch.y
    ev["sec"], ev["nsec"] = np.divmod(t, NS_PER_S)
    ev["polarity"] = np.asarray(batch.p) > 0
    return head + ev.tobytes()

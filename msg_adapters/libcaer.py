"""``libcaer`` (uncompressed libcaer polarity events) payloads of ``EventPacket``.

8 bytes per event, ``{uint32 data; int32 timestamp}`` (event_camera_codecs
``libcaer_decoder.h``): ``data`` bit 0 valid mark (not checked, as upstream),
bit 1 polarity, bits 2-16 y, bits 17-31 x; ``timestamp`` is a 31-bit µs
counter.  ``t_ns = time_base + rollovers * 2^31 * 1000 + timestamp * 1000``,
a rollover being a timestamp smaller than the previous one in the same packet.
Stateless across packets.
"""

from __future__ import annotations

import numpy as np

from e2depth_ros.errors import DecodeError
from msg_adapters.payload import PayloadDecoderBase, require_whole

__all__ = ["ENCODING", "LibcaerDecoder", "encode_libcaer"]

ENCODING = "libcaer"
EVENT_SIZE = 8
VALID_BIT = 0
POLARITY_SHIFT = 1
Y_SHIFT = 2
X_SHIFT = 17
COORD_MASK = 0x7FFF
TS_OVERFLOW_SHIFT = 31
NS_PER_US = 1000


def _dtype(big_endian: bool) -> np.dtype:
    order = ">" if big_endian else "<"
    return np.dtype([("data", order + "u4"), ("ts", order + "i4")])


class LibcaerDecoder(PayloadDecoderBase):
    """libcaer decoder; stateless, every packet carries its own time base."""

    ENCODING = ENCODING
    UNIT = EVENT_SIZE
    UNIT_NAME = "8-byte events"
    WORD = 4

    def bad_word(self, index: int, value: int, count: int) -> DecodeError:
        del count
        return DecodeError(f"{ENCODING}: negative timestamp {value} µs at event {index} (not a 31-bit counter)")

    def decode(
        self, payload: np.ndarray, time_base: int, big_endian: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, t ns, p ±1) of one packet's payload (uint8 bytes)."""
        require_whole(payload, EVENT_SIZE, ENCODING, self.UNIT_NAME)
        ev = payload.view(_dtype(big_endian))
        data = ev["data"]
        ts = ev["ts"].astype(np.int64)
        if ts.size and ts.min() < 0:
            i = int(np.argmax(ts < 0))
            raise self.bad_word(i, int(ts[i]), ts.size)
        rollovers = np.zeros(ts.shape[0], np.int64)
        np.cumsum(ts[1:] < ts[:-1], out=rollovers[1:])
        t = (rollovers << TS_OVERFLOW_SHIFT) + ts
        t *= NS_PER_US
        t += int(time_base)
        x = (data >> X_SHIFT) & COORD_MASK
        y = (data >> Y_SHIFT) & COORD_MASK
        p = ((data >> POLARITY_SHIFT) & 1).astype(np.int8)
        return x, y, t, (p << 1) - 1


def encode_libcaer(
    x: np.ndarray, y: np.ndarray, t: np.ndarray, p: np.ndarray, time_base: int, big_endian: bool
) -> bytes:
    """libcaer events for time-sorted events; µs offsets from ``time_base`` wrap at 2^31 (marked valid)."""
    off = (np.asarray(t, np.int64) - int(time_base)) // NS_PER_US
    if off.size and (off.min() < 0 or np.any(np.diff(off) < 0) or np.any(np.diff(off) >= 1 << TS_OVERFLOW_SHIFT)):
        msg = "libcaer needs time-sorted µs offsets from time_base >= 0 with steps below 2^31 µs"
        raise ValueError(msg)
    x = np.asarray(x, np.uint32)
    y = np.asarray(y, np.uint32)
    if x.size and (x.max() > COORD_MASK or y.max() > COORD_MASK):
        msg = f"libcaer coordinates are 15 bits: got x max {x.max()}, y max {y.max()}"
        raise ValueError(msg)
    ev = np.empty(off.shape[0], _dtype(big_endian))
    on = (np.asarray(p) > 0).astype(np.uint32)
    ev["data"] = (x << X_SHIFT) | (y << Y_SHIFT) | (on << POLARITY_SHIFT) | (1 << VALID_BIT)
    ev["ts"] = off & ((1 << TS_OVERFLOW_SHIFT) - 1)
    return ev.tobytes()

"""``mono`` (deprecated) payloads of ``EventPacket``: one 64-bit word per event.

Bits (event_camera_codecs ``mono_decoder.h``): 63 polarity (1 = ON), 48-62 y,
32-47 x, 0-31 dt in ns; ``t_ns = time_base + dt``.  Stateless.
"""

from __future__ import annotations

import numpy as np

from msg_adapters.payload import PayloadDecoderBase, require_whole

__all__ = ["ENCODING", "MonoDecoder", "encode_mono"]

ENCODING = "mono"
EVENT_SIZE = 8
POLARITY_SHIFT = 63
Y_SHIFT = 48
Y_MASK = 0x7FFF
X_SHIFT = 32
X_MASK = 0xFFFF
DT_MASK = 0xFFFFFFFF


class MonoDecoder(PayloadDecoderBase):
    """mono decoder; stateless, every packet carries its own time base."""

    ENCODING = ENCODING
    UNIT = WORD = EVENT_SIZE
    UNIT_NAME = "8-byte events"

    def decode(
        self, payload: np.ndarray, time_base: int, big_endian: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, t ns, p ±1) of one packet's payload (uint8 bytes)."""
        require_whole(payload, EVENT_SIZE, ENCODING, self.UNIT_NAME)
        words = payload.view(">u8" if big_endian else "<u8")
        t = (words & DT_MASK).astype(np.int64)
        t += int(time_base)
        x = ((words >> X_SHIFT) & X_MASK).astype(np.uint16)
        y = ((words >> Y_SHIFT) & Y_MASK).astype(np.uint16)
        p = (words >> POLARITY_SHIFT).astype(np.int8)
        return x, y, t, (p << 1) - 1


def encode_mono(x: np.ndarray, y: np.ndarray, t: np.ndarray, p: np.ndarray, time_base: int, big_endian: bool) -> bytes:
    """mono words; ``t - time_base`` must lie in ``[0, 2^32)`` ns (4.29 s per packet)."""
    dt = np.asarray(t, np.int64) - int(time_base)
    if dt.size and (dt.min() < 0 or dt.max() > DT_MASK):
        msg = f"mono needs t - time_base in [0, 2^32) ns, got {int(dt.min())}..{int(dt.max())}"
        raise ValueError(msg)
    x = np.asarray(x, np.uint64)
    y = np.asarray(y, np.uint64)
    if y.size and y.max() > Y_MASK:
        msg = f"mono y is 15 bits: got y max {y.max()}"
        raise ValueError(msg)
    on = (np.asarray(p) > 0).astype(np.uint64)
    words = (on << np.uint64(POLARITY_SHIFT)) | (y << np.uint64(Y_SHIFT)) | (x << np.uint64(X_SHIFT))
    words |= dt.astype(np.uint64)
    return words.astype(">u8" if big_endian else "<u8").tobytes()

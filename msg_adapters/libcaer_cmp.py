"""``libcaer_cmp`` (compressed DAVIS, libcaer_driver's default) payloads of ``EventPacket``.

16-bit words, code in bits 12-15 (layouts as in event_camera_codecs
``libcaer_cmp_types.h``/``libcaer_cmp_decoder.h``).  Time is
``t_ns = time_base + ((high << 12) | low) * 1000``: the 24-bit µs offset is
relative to ``time_base`` and restarts at 0 in every message, while the
current x, the vector base y and the vector polarity carry over between
packets (decoder state).  Codes 6-15 are ignored, as upstream does.  The
compiled scan (:mod:`msg_adapters.kernels`) runs by default; this numpy
decoder is the fallback.
"""

from __future__ import annotations

import numpy as np

from msg_adapters.payload import state_field
from msg_adapters.tokens import (
    PAYLOAD_MASK,
    TokenDecoderBase,
    as_words,
    changed,
    counts_at,
    in_chunks,
    interleave,
    last_or,
    last_value,
    merge_events,
    running_count,
    select,
    sign,
    table,
    take_in_range,
)

__all__ = ["ENCODING", "LibcaerCmpDecoder", "encode_libcaer_cmp"]

ENCODING = "libcaer_cmp"
TIME_HIGH = 0  # bits 12-23 of the µs offset
TIME_LOW = 1  # bits 0-11 of the µs offset
ADDR_X = 2  # x bits 0-10; sets the current x
ADDR_Y = 3  # y bits 0-10, polarity bit 11; emits one event at the current x
VECT_BASE_Y = 4  # base y bits 0-10, polarity bit 11
VECT_8 = 5  # 8-bit valid mask: events at y = base + i; base += 8
COORD_MASK = 0x7FF
POLARITY_BIT = 11
VECT_BITS = 8
OFFSET_BITS = 24
NS_PER_US = 1000


class LibcaerCmpDecoder(TokenDecoderBase):
    """Stateful libcaer_cmp decoder for one stream (carried fields: the ``state`` slots below)."""

    ENCODING = ENCODING
    x = state_field(0)
    base_y = state_field(1)
    polarity = state_field(2)

    def reset(self) -> None:
        self.x = 0
        self.base_y = 0
        self.polarity = 0
        self._high = 0  # time words: restart at 0 in every packet
        self._low = 0
        self._time_base = 0

    def decode(
        self, payload: np.ndarray, time_base: int, big_endian: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, t ns, p ±1) of one packet's payload (uint8 bytes)."""
        words = as_words(payload, big_endian, ENCODING)
        self._high = self._low = 0
        self._time_base = int(time_base)
        return in_chunks(words, self._decode_words)

    def _decode_words(self, code: np.ndarray, words: np.ndarray) -> tuple[np.ndarray, ...]:
        """(x u16, y u16, t i64 ns, p i8 ±1) of a run of words, updating the decoder state.

        Times are looked up in ns tables (``time_base`` and the µs scale folded
        into the few TIME_HIGH entries), so no pass over the events rescales them.
        """
        # VECT_BASE_Y, VECT_8 or an ignored code 6-15 needs the general path; address/time words alone do not
        if (code >= VECT_BASE_Y).any():
            token, y, p = self._with_vectors(code, words & PAYLOAD_MASK)
        else:
            token = (code == ADDR_Y).nonzero()[0]
            single = take_in_range(words, token)
            y, p = single & COORD_MASK, sign(single, POLARITY_BIT)
        n_x, n_high, n_low = counts_at(code, (ADDR_X, TIME_HIGH, TIME_LOW), token)
        xs = table(self.x, select(words, code == ADDR_X) & COORD_MASK)
        highs = table(self._high, select(words, code == TIME_HIGH) & PAYLOAD_MASK)
        lows = table(self._low, select(words, code == TIME_LOW) & PAYLOAD_MASK)
        self.x, self._high, self._low = int(xs[-1]), int(highs[-1]), int(lows[-1])
        high_ns = np.multiply(highs, NS_PER_US << 12, dtype=np.int64)  # (high << 12) µs in ns
        high_ns += self._time_base
        t = take_in_range(high_ns, n_high)
        t += take_in_range(np.multiply(lows, NS_PER_US, dtype=np.int64), n_low)
        return take_in_range(xs, n_x), y, t, p

    def _with_vectors(self, code: np.ndarray, val: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(token, y u16, p i8) of the ADDR_Y and VECT_8 events in token order; updates base y and polarity."""
        single = np.flatnonzero(code == ADDR_Y)
        is_base = code == VECT_BASE_Y
        bases = np.compress(is_base, val)
        is_v8 = code == VECT_8
        # base y at a VECT_8 = last VECT_BASE_Y (or carried) + 8 per VECT_8 since it
        vpos = np.flatnonzero(is_v8)
        n8 = running_count(is_v8)
        ref = (bases & COORD_MASK).astype(np.int64) - VECT_BITS * n8[is_base]
        base = last_value(is_base, ref, self.base_y, vpos) + VECT_BITS * (n8[vpos] - 1)
        vpol = last_value(is_base, bases >> POLARITY_BIT, self.polarity, vpos)
        masks = val[vpos] & 0xFF
        token, y, p = merge_events(val, single, vpos, masks, VECT_BITS, base, vpol, (COORD_MASK, POLARITY_BIT))
        self.base_y = (last_or(ref, self.base_y) + VECT_BITS * int(n8[-1])) & 0xFFFF
        self.polarity = last_or(bases >> POLARITY_BIT, self.polarity)
        return token, y, p


def encode_libcaer_cmp(
    x: np.ndarray, y: np.ndarray, t: np.ndarray, p: np.ndarray, time_base: int, big_endian: bool
) -> bytes:
    """libcaer_cmp words for time-sorted events: TIME_HIGH / TIME_LOW / ADDR_X when they change, then ADDR_Y.

    The µs offset ``(t - time_base) // 1000`` (the format's resolution) must lie
    in ``[0, 2^24)``; the first event always writes the time words and its x, so
    a packet decodes without state from earlier packets.
    """
    n = int(np.asarray(t).shape[0])
    if n == 0:
        return b""
    off = (np.asarray(t, np.int64) - int(time_base)) // NS_PER_US
    if off.min() < 0 or off.max() >= 1 << OFFSET_BITS or np.any(np.diff(off) < 0):
        msg = (
            f"libcaer_cmp needs time-sorted µs offsets from time_base in [0, 2^24), "
            f"got {int(off.min())}..{int(off.max())}"
        )
        raise ValueError(msg)
    x = np.asarray(x, np.int64)
    y = np.asarray(y, np.int64)
    if x.max() > COORD_MASK or y.max() > COORD_MASK:
        msg = f"libcaer_cmp coordinates are 11 bits: got x max {x.max()}, y max {y.max()}"
        raise ValueError(msg)
    high, low = off >> 12, off & 0xFFF
    word_y = (ADDR_Y << 12) | (np.asarray(p) > 0).astype(np.int64) << POLARITY_BIT | y
    prefix = [
        (changed(high), (TIME_HIGH << 12) | high),
        (changed(low), (TIME_LOW << 12) | low),
        (changed(x), (ADDR_X << 12) | x),
    ]
    return interleave(prefix, word_y, big_endian)

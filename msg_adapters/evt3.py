"""``evt3`` (Prophesee EVT 3.0) payloads of ``event_camera_msgs/msg/EventPacket``.

16-bit words, code in bits 12-15 (layouts as in event_camera_codecs
``evt3_types.h``/``evt3_decoder.h``).  The decoder is stateful across packets
(current y, time high with 24-bit rollovers, time low, vector base x and
polarity, whether a valid time has been seen).  It runs the compiled scan
(:mod:`msg_adapters.kernels`), or this numpy decoder, vectorised with running
counts (:mod:`msg_adapters.tokens`), as the fallback.  Time: ``t_ns = ((rollovers << 24) |
high << 12 | low) * 1000``; like the upstream decoder the packet's
``time_base`` is not used (metavision_driver sets it to 0), and nothing is
emitted before a TIME_HIGH followed by a TIME_LOW has been seen.
"""

from __future__ import annotations

import numpy as np

from e2depth_ros.errors import DecodeError
from msg_adapters.payload import state_field
from msg_adapters.tokens import (
    PAYLOAD_MASK,
    TokenDecoderBase,
    as_words,
    changed,
    codes,
    counts_at,
    in_chunks,
    interleave,
    last_or,
    last_value,
    merge_events,
    select,
    sign,
    table,
    take_in_range,
)

__all__ = ["ENCODING", "Evt3Decoder", "encode_evt3"]

ENCODING = "evt3"
ADDR_Y = 0  # y bits 0-10, system type bit 11; sets the current y
ADDR_X = 2  # x bits 0-10, polarity bit 11; emits one event
VECT_BASE_X = 3  # base x bits 0-10, polarity bit 11
VECT_12 = 4  # 12-bit valid mask, x = base + i; base += 12
VECT_8 = 5  # 8-bit valid mask; base += 8
TIME_LOW = 6  # low 12 bits of the µs time
CONTINUED_4 = 7
TIME_HIGH = 8  # bits 12-23 of the µs time
EXT_TRIGGER = 10
OTHERS = 14
CONTINUED_12 = 15
KNOWN_CODES = (
    ADDR_Y,
    ADDR_X,
    VECT_BASE_X,
    VECT_12,
    VECT_8,
    TIME_LOW,
    CONTINUED_4,
    TIME_HIGH,
    EXT_TRIGGER,
    OTHERS,
    CONTINUED_12,
)
COORD_MASK = 0x7FF
POLARITY_BIT = 11
#: a TIME_HIGH this much smaller than the last one is jitter, not a 24-bit wrap (upstream MIN_DISTANCE)
ROLLOVER_MIN_DISTANCE = 10
ROLLOVER_SHIFT = 24
#: larger jumps between consecutive events cannot be told from time-high jitter after a wrap
MAX_ENCODABLE_GAP_US = (1 << ROLLOVER_SHIFT) - (ROLLOVER_MIN_DISTANCE + 1) * (1 << 12)
NS_PER_US = 1000
#: bit c set for every code c outside KNOWN_CODES (also read by the compiled scan)
UNKNOWN_BITS = sum(1 << c for c in range(16) if c not in KNOWN_CODES)
#: bit c set for the vector codes (which need the general numpy path)
_VECTOR_BITS = (1 << VECT_BASE_X) | (1 << VECT_12) | (1 << VECT_8)


class Evt3Decoder(TokenDecoderBase):
    """Stateful evt3 decoder for one stream (one sensor; carried fields: the ``state`` slots below)."""

    ENCODING = ENCODING
    y = state_field(0)
    time_low = state_field(1)
    time_high = state_field(2)  # rollover bits << 24 | high << 12, as upstream's timeHigh_
    polarity = state_field(3)
    base_x = state_field(4)
    has_valid_time = state_field(5)

    def bad_word(self, index: int, value: int, count: int) -> DecodeError:
        return DecodeError(f"{ENCODING}: unsupported code {value} at word {index} of {count}")

    def reset(self) -> None:
        self.y = 0
        self.time_low = 0
        self.time_high = 0
        self.polarity = 0
        self.base_x = 0
        self.has_valid_time = False
        self._vectors = False

    def decode(
        self, payload: np.ndarray, time_base: int, big_endian: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, t ns, p ±1) of one packet's payload (uint8 bytes); ``time_base`` is ignored.

        The whole packet is validated before any state changes, so a DecodeError leaves the stream state intact.
        """
        del time_base
        words = as_words(payload, big_endian, ENCODING)
        code = codes(words)
        n = int(code.shape[0])
        start = 0 if self.has_valid_time else self._find_valid_time(code)
        found = start >= 0
        start = start if found else n
        # the set of codes present, as bits: one vector shift and one OR reduction over the packet
        present = int(np.bitwise_or.reduce(np.uint16(1) << code[start:], initial=0))
        if present & UNKNOWN_BITS:
            i = start + int(np.argmax((np.uint16(UNKNOWN_BITS) >> code[start:]) & 1))
            raise self.bad_word(i, int(code[i]), n)
        if start:
            # upstream skips everything but the time words before the first valid time
            code = code.copy()
            head = code[:start]
            head[(head != TIME_HIGH) & (head != TIME_LOW)] = CONTINUED_4
        self.has_valid_time = found
        self._vectors = bool(present & _VECTOR_BITS)
        return in_chunks(words, self._decode_words, code)

    def _decode_words(self, code: np.ndarray, words: np.ndarray) -> tuple[np.ndarray, ...]:
        """(x u16, y u16, t i64 ns, p i8 ±1) of a run of words (words before the first valid time already neutralised).

        Times are looked up in ns tables (the µs scale folded into the table
        entries), so no pass over the events rescales them.
        """
        if self._vectors:  # the packet has vector words (codes 3-5): the general path, for every chunk
            token, x, p = self._with_vectors(code, words & PAYLOAD_MASK)
        else:
            token = (code == ADDR_X).nonzero()[0]
            single = take_in_range(words, token)
            x, p = single & COORD_MASK, sign(single, POLARITY_BIT)
        n_y, n_high, n_low = counts_at(code, (ADDR_Y, TIME_HIGH, TIME_LOW), token)
        ys = table(self.y, select(words, code == ADDR_Y) & COORD_MASK)
        highs = table(self.time_high, self._high_times(select(words, code == TIME_HIGH) & PAYLOAD_MASK))
        lows = table(self.time_low, select(words, code == TIME_LOW) & PAYLOAD_MASK)
        self.y, self.time_high, self.time_low = int(ys[-1]), int(highs[-1]), int(lows[-1])
        # high entries have their low 12 bits clear, so high | low == high + low
        t = take_in_range(highs * NS_PER_US, n_high)
        t += take_in_range(np.multiply(lows, NS_PER_US, dtype=np.int64), n_low)
        return x, take_in_range(ys, n_y), t, p

    def _with_vectors(self, code: np.ndarray, val: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(token, x u16, p i8) of the ADDR_X, VECT_12 and VECT_8 events in token order; updates base x, polarity."""
        n = int(code.shape[0])
        single = np.flatnonzero(code == ADDR_X)
        is_base = code == VECT_BASE_X
        bases = np.compress(is_base, val)
        advance = np.zeros(n, np.int64)
        advance[code == VECT_12] = 12
        advance[code == VECT_8] = 8
        vpos = np.flatnonzero(advance)
        masks = np.where(advance[vpos] == 12, val[vpos], val[vpos] & 0xFF)
        # base x at a vector word = last VECT_BASE_X (or carried) + the advances since it
        cadv = np.cumsum(advance)
        ref = (bases & COORD_MASK).astype(np.int64) - cadv[is_base]
        base = last_value(is_base, ref, self.base_x, vpos) + cadv[vpos] - advance[vpos]
        vpol = last_value(is_base, bases >> POLARITY_BIT, self.polarity, vpos)
        token, x, p = merge_events(val, single, vpos, masks, 12, base, vpol, (COORD_MASK, POLARITY_BIT))
        self.base_x = (last_or(ref, self.base_x) + int(cadv[-1])) & 0xFFFF
        self.polarity = last_or(bases >> POLARITY_BIT, self.polarity)
        return token, x, p

    def _find_valid_time(self, code: np.ndarray) -> int:
        """Index after the first TIME_LOW preceded by a TIME_HIGH, or -1 if none (upstream findValidTime)."""
        highs = np.flatnonzero(code == TIME_HIGH)
        if highs.size == 0:
            return -1
        lows = np.flatnonzero(code[highs[0] :] == TIME_LOW)
        if lows.size == 0:
            return -1
        return int(highs[0] + lows[0] + 1)

    def _high_times(self, highs: np.ndarray) -> np.ndarray:
        """Full time-high value (rollover bits included) after each TIME_HIGH word."""
        h = highs.astype(np.int64)
        prev = np.concatenate((np.array([(self.time_high >> 12) & 0xFFF]), h[:-1]))
        # prev - h > MIN_DISTANCE already implies h < prev (upstream tests both)
        rollovers = np.cumsum(prev[: h.size] - h > ROLLOVER_MIN_DISTANCE)
        rollovers += self.time_high >> ROLLOVER_SHIFT
        return (rollovers << ROLLOVER_SHIFT) | (h << 12)


def encode_evt3(x: np.ndarray, y: np.ndarray, t: np.ndarray, p: np.ndarray, time_base: int, big_endian: bool) -> bytes:
    """evt3 words for time-sorted events: TIME_HIGH / TIME_LOW / ADDR_Y when they change, then ADDR_X.

    Times are sensor µs ``t // 1000`` (the format's resolution) and only their
    low 24 bits are written: the decoder restores rollovers from the stream, so
    a stream must start below 2^24 µs (16.78 s), as a Prophesee sensor clock does.
    Every packet opens with TIME_HIGH, TIME_LOW and ADDR_Y, so packets decode on
    their own.  ``time_base`` is not used by the format (written to the message only).
    """
    del time_base
    n = int(np.asarray(t).shape[0])
    if n == 0:
        return b""
    us = np.asarray(t, np.int64) // NS_PER_US
    if us.min() < 0 or np.any(np.diff(us) < 0):
        msg = "evt3 encoding needs non-negative, time-sorted event times"
        raise ValueError(msg)
    jump = int(np.diff(us).max()) if n > 1 else 0
    if jump >= MAX_ENCODABLE_GAP_US:
        msg = f"evt3 cannot encode a time jump of {jump} µs (>= {MAX_ENCODABLE_GAP_US}): rollover ambiguous"
        raise ValueError(msg)
    x = np.asarray(x, np.int64)
    y = np.asarray(y, np.int64)
    if x.max() > COORD_MASK or y.max() > COORD_MASK:
        msg = f"evt3 coordinates are 11 bits: got x max {x.max()}, y max {y.max()}"
        raise ValueError(msg)
    us24 = us & ((1 << ROLLOVER_SHIFT) - 1)
    high, low = us24 >> 12, us24 & 0xFFF
    f_high = changed(us >> 12)
    f_low = changed(low) | f_high
    word_x = (ADDR_X << 12) | (np.asarray(p) > 0).astype(np.int64) << POLARITY_BIT | x
    prefix = [(f_high, (TIME_HIGH << 12) | high), (f_low, (TIME_LOW << 12) | low), (changed(y), (ADDR_Y << 12) | y)]
    return interleave(prefix, word_x, big_endian)

"""Compiled (numba, nopython) scans of the event wire formats; imported only through :mod:`msg_adapters.backend`.

Why compiled: the token formats are state machines, and a numpy decode needs
dozens of whole-array passes and calls per packet, so a driver's small packets
cost tens of µs each.  One loop per packet fuses decoding, the geometry check
(out-of-sensor events are dropped and counted, never clamped) and the write
into the caller's output arrays.

Contract shared by every scan (``scan(buf, start, nbytes, time_base, width,
height, state, block, off)``):

* ``buf[start : start + nbytes]`` is the payload in little-endian words
  (:class:`~msg_adapters.payload.PayloadDecoderBase` swaps big-endian payloads
  first); ``buf`` is ``bytes`` or a uint8 array.  For ``dvs`` ``nbytes`` is
  the event count.
* Events are written from slot ``off`` of the output ``block`` (uint8, with
  the x/y/t/p regions of :class:`msg_adapters.backend.Arena`); p is ±1.
* The return value is the number of events kept (>= 0), :data:`NEED_SPACE`
  when they do not fit (``state[OUT]`` then holds the slots needed: the token
  scans write a candidate event for every vector bit, so they need one spare
  slot) or :data:`BAD_WORD` for a malformed payload (``state[OUT]`` holds the
  word or event index, ``state[OUT + 1]`` the offending value).
* ``state`` holds the decoder's carried fields (``state[:OUT]``, named in the
  decoder modules) and two result slots.  The carried fields are written back
  only on success, so a failing packet leaves the stream state unchanged.
  After a success ``state[OUT + 1]`` holds the number of events dropped for
  lying outside the sensor.

Explicit signatures make the dispatchers compile (or load from the disk cache)
when :func:`compile_scan` runs, never on a live message; a call with other
argument types raises instead of compiling.
"""

from __future__ import annotations

import numpy as np
from numba import njit, types

# The format constants are read from the decoder modules and frozen into the compiled code.  numba's disk
# cache is keyed on this file alone: after changing a constant there, touch this file to recompile.
from msg_adapters import evt3, libcaer, libcaer_cmp, mono
from msg_adapters.backend import BAD_WORD, EVENT_BYTES, NEED_SPACE, OUT

__all__ = ["SCANS", "compile_scan"]

_COORD = evt3.COORD_MASK  # 11-bit coordinates in both token formats
_NS_PER_US = 1000
_NS_PER_S = 1_000_000_000
_ROLL = 1 << evt3.ROLLOVER_SHIFT
_ONE = np.uint64(1)

_opts = {"cache": True, "nogil": True}


@njit(inline="always", **_opts)
def _view(buf, start: int, nbytes: int, dtype):  # -> 1-D array of dtype
    """The payload as words of ``dtype`` (zero-copy; x86 and arm64 load unaligned words natively)."""
    return np.frombuffer(buf, np.uint8)[start : start + nbytes].view(dtype)


@njit(inline="always", **_opts)
def _outputs(block, off: int):  # -> (x u16, y u16, t i64, p i8) slots from ``off``
    """The typed regions of an output block (see :class:`msg_adapters.backend.Arena`), from slot ``off``."""
    cap = block.shape[0] // EVENT_BYTES
    t = block[: 8 * cap].view(np.int64)
    x = block[8 * cap : 10 * cap].view(np.uint16)
    y = block[10 * cap : 12 * cap].view(np.uint16)
    return x[off:], y[off:], t[off:], block[12 * cap : 13 * cap].view(np.int8)[off:]


@njit(inline="always", **_opts)
def _bits(v: int) -> int:
    """Population count of a 12-bit vector mask."""
    v = v - ((v >> 1) & 0x555)
    v = (v & 0x333) + ((v >> 2) & 0x333)
    v = (v + (v >> 4)) & 0x0F0F
    return (v + (v >> 8)) & 0x1F


@njit(inline="always", **_opts)
def _put(ox, oy, ot, op, k: int, x: int, y: int, t: int, on: int) -> None:
    """Write one event at slot ``k`` (``on`` is 0/1)."""
    ox[k] = x
    oy[k] = y
    ot[k] = t
    op[k] = 2 * on - 1


@njit(inline="always", **_opts)
def _fits(state, ot, slots: int) -> bool:
    """Whether ``slots`` events fit the output from the current slot; if not, record the need (NEED_SPACE)."""
    if slots <= ot.shape[0]:
        return True
    state[OUT] = slots
    return False


@njit(**_opts)
def _finish(ox, oy, ot, op, n: int, width: int, height: int, state) -> int:
    """Drop (never clamp) the events of slots ``:n`` outside the sensor; record the count; return those kept.

    The count is a branch-free vectorised pass; the compaction only runs when something is outside.
    """
    dropped = 0
    for k in range(n):
        dropped += (ox[k] >= width) | (oy[k] >= height)
    state[OUT + 1] = dropped
    if dropped == 0:
        return n
    kept = 0
    for i in range(n):
        if ox[i] < width and oy[i] < height:
            ox[kept], oy[kept], ot[kept], op[kept] = ox[i], oy[i], ot[i], op[i]
            kept += 1
    return kept


@njit(**_opts)
def _token_slots(words, addr: int, v12: int, v8: int, room: int) -> int:
    """Slots the events of ``words`` need (one per ``addr`` word and set vector bit, plus one spare).

    First a vectorised upper bound (12 or 8 per vector word); the exact count,
    with its population counts, runs only when the bound exceeds ``room``.
    """
    a, b, d = np.uint64(addr), np.uint64(v12), np.uint64(v8)
    bound = np.uint64(0)  # 64 bits: 12 per word overflows 32 bits for a payload over 700 MB
    for i in range(words.shape[0]):
        c = np.uint64(words[i]) >> np.uint64(12)
        bound += np.uint64(c == a) + np.uint64(12) * np.uint64(c == b) + np.uint64(8) * np.uint64(c == d)
    if np.int64(bound) < room:
        return np.int64(bound) + 1
    need = 1
    for i in range(words.shape[0]):
        w = np.int64(words[i])
        c = w >> 12
        need += (c == addr) + (c == v12) * _bits(w & 0xFFF) + (c == v8) * _bits(w & 0xFF)
    return need


@njit(inline="always", **_opts)
def _tokens_fit(state, ot, words, addr: int, v12: int, v8: int, most: int) -> bool:
    """:func:`_fits` for a token payload of at most ``most`` events per word, counted only when that might not fit.

    The scans write a candidate event at slot k for every vector bit (libcaer_cmp: for every word), so one
    slot beyond the events must exist.
    """
    return most * words.shape[0] < ot.shape[0] or _fits(state, ot, _token_slots(words, addr, v12, v8, ot.shape[0]))


@njit(inline="always", **_opts)
def _evt3_high(high: int, v: int) -> int:
    """TIME_HIGH update with upstream's 24-bit wrap rule (a drop of more than MIN_DISTANCE is a wrap)."""
    if ((high >> 12) & 0xFFF) - v > evt3.ROLLOVER_MIN_DISTANCE:
        high += _ROLL
    return (high & -_ROLL) | (v << 12)


def _scan_evt3(buf, start, nbytes, time_base, width, height, state, block, off):
    """evt3 packet: one pass of the state machine; codes validated in the same pass, state written at the end."""
    words = _view(buf, start, nbytes, np.uint16)
    ox, oy, ot, op = _outputs(block, off)  # from here on slots count from 0
    n = words.shape[0]
    found = state[5] != 0
    y, low, high, pol, base = state[0], state[1], state[2], state[3], state[4]
    # upstream findValidTime: events start after the first TIME_LOW preceded by a TIME_HIGH in one packet;
    # before it only the time words count
    first = 0
    if not found:
        seen_high = False
        first = n
        for i in range(n):
            w = np.int64(words[i])
            c, v = w >> 12, w & 0xFFF
            if c == evt3.TIME_HIGH:
                high = _evt3_high(high, v)
                seen_high = True
            elif c == evt3.TIME_LOW:
                low = v
                if seen_high:
                    first = i + 1
                    found = True
                    break
    body = words[first:]  # sliced, so that indices start at 0 (no negative-index checks in the loops)
    if not _tokens_fit(state, ot, body, evt3.ADDR_X, evt3.VECT_12, evt3.VECT_8, 12):
        return NEED_SPACE
    k = np.uint64(0)  # unsigned slot index: no negative-index wraparound check on the four stores
    bad = 0
    t = (high | low) * _NS_PER_US
    for i in range(body.shape[0]):
        w = np.int64(body[i])
        c, v = w >> 12, w & 0xFFF
        bad |= (evt3.UNKNOWN_BITS >> c) & 1
        # most frequent first; a switch of branches beats branch-free selects here (measured)
        if c == evt3.ADDR_X:
            _put(ox, oy, ot, op, k, v & _COORD, y, t, v >> 11)
            k += _ONE
        elif c == evt3.ADDR_Y:
            y = v & _COORD
        elif c == evt3.TIME_LOW:
            low = v
            t = (high | low) * _NS_PER_US
        elif c == evt3.TIME_HIGH:
            high = _evt3_high(high, v)
            t = (high | low) * _NS_PER_US
        elif c == evt3.VECT_BASE_X:
            base, pol = v & _COORD, v >> 11
        elif c == evt3.VECT_12 or c == evt3.VECT_8:
            nbits = 12 if c == evt3.VECT_12 else 8
            for b in range(nbits):  # every bit writes, only set bits advance: no branch per bit
                _put(ox, oy, ot, op, k, (base + b) & 0xFFFF, y, t, pol)
                k += np.uint64((v >> b) & 1)
            base = (base + nbits) & 0xFFFF
    if bad:
        for i in range(body.shape[0]):
            c = np.int64(body[i]) >> 12
            if (evt3.UNKNOWN_BITS >> c) & 1:
                state[OUT] = first + i
                state[OUT + 1] = c
                return BAD_WORD
    state[0], state[1], state[2], state[3], state[4], state[5] = y, low, high, pol, base, found
    return _finish(ox, oy, ot, op, np.int64(k), width, height, state)


def _scan_libcaer_cmp(buf, start, nbytes, time_base, width, height, state, block, off):
    """libcaer_cmp packet: time words restart at 0; x, vector base y and polarity carry over."""
    words = _view(buf, start, nbytes, np.uint16)
    ox, oy, ot, op = _outputs(block, off)
    n = words.shape[0]
    if not _tokens_fit(state, ot, words, libcaer_cmp.ADDR_Y, -1, libcaer_cmp.VECT_8, 8):
        return NEED_SPACE
    x, base, pol = state[0], state[1], state[2]
    high = low = 0
    k = np.uint64(0)
    for i in range(n):
        w = np.int64(words[i])
        c, v = w >> 12, w & 0xFFF
        # branch-free for the address and time words (measured 1.2-1.8x faster than branches on driver-like
        # streams, whose irregular time words defeat prediction): every word writes an ADDR_Y event, only
        # ADDR_Y advances, and the state updates are masks (-1 where the code matches)
        _put(ox, oy, ot, op, k, x, v & _COORD, time_base + (high | low) * _NS_PER_US, v >> 11)
        k += np.uint64(c == libcaer_cmp.ADDR_Y)
        m = -np.int64(c == libcaer_cmp.ADDR_X)
        x = (x & ~m) | (v & _COORD & m)
        m = -np.int64(c == libcaer_cmp.TIME_HIGH)
        high = (high & ~m) | ((v << 12) & m)
        m = -np.int64(c == libcaer_cmp.TIME_LOW)
        low = (low & ~m) | (v & m)
        if c == libcaer_cmp.VECT_BASE_Y:
            base, pol = v & _COORD, v >> 11
        elif c == libcaer_cmp.VECT_8:
            t = time_base + (high | low) * _NS_PER_US
            for b in range(8):
                _put(ox, oy, ot, op, k, x, (base + b) & 0xFFFF, t, pol)
                k += np.uint64((v >> b) & 1)
            base = (base + 8) & 0xFFFF
    state[0], state[1], state[2] = x, base, pol
    return _finish(ox, oy, ot, op, np.int64(k), width, height, state)


def _scan_libcaer(buf, start, nbytes, time_base, width, height, state, block, off):
    """libcaer packet: 8-byte {u32 data, i32 ts}; a ts below the previous one is a 2^31 µs rollover."""
    data = _view(buf, start, nbytes, np.uint32)
    ts = _view(buf, start, nbytes, np.int32)
    ox, oy, ot, op = _outputs(block, off)
    n = data.shape[0] >> 1
    if not _fits(state, ot, n):
        return NEED_SPACE
    prev = 0
    roll = 0
    for i in range(n):
        s = np.int64(ts[2 * i + 1])
        if s < 0:
            state[OUT] = i
            state[OUT + 1] = s
            return BAD_WORD
        roll += (s < prev) << libcaer.TS_OVERFLOW_SHIFT
        prev = s
        d = np.int64(data[2 * i])
        x, y = (d >> libcaer.X_SHIFT) & libcaer.COORD_MASK, (d >> libcaer.Y_SHIFT) & libcaer.COORD_MASK
        _put(ox, oy, ot, op, i, x, y, time_base + (roll + s) * _NS_PER_US, (d >> libcaer.POLARITY_SHIFT) & 1)
    return _finish(ox, oy, ot, op, n, width, height, state)


def _scan_mono(buf, start, nbytes, time_base, width, height, state, block, off):
    """mono packet: 64-bit words, polarity bit 63, y bits 48-62, x bits 32-47, dt ns bits 0-31."""
    words = _view(buf, start, nbytes, np.uint32)
    ox, oy, ot, op = _outputs(block, off)
    n = words.shape[0] >> 1
    if not _fits(state, ot, n):
        return NEED_SPACE
    for i in range(n):
        hi = np.int64(words[2 * i + 1])  # bits 32-63
        x, y = (hi >> (mono.X_SHIFT - 32)) & mono.X_MASK, (hi >> (mono.Y_SHIFT - 32)) & mono.Y_MASK
        _put(ox, oy, ot, op, i, x, y, time_base + np.int64(words[2 * i]), hi >> (mono.POLARITY_SHIFT - 32))
    return _finish(ox, oy, ot, op, n, width, height, state)


def _scan_dvs(buf, start, nbytes, time_base, width, height, state, block, off):
    """dvs_msgs CDR, little endian: ``nbytes`` is the event count, ``time_base`` is unused.

    Read as 16-bit halves from ``start - 2``, so event k >= 1 starts at half ``8 k`` (x, y,
    pad, sec lo/hi, nsec lo/hi, then the polarity byte); event 0 has no pad.
    """
    n = nbytes
    ox, oy, ot, op = _outputs(block, off)
    if not _fits(state, ot, n):
        return NEED_SPACE
    if n == 0:
        return _finish(ox, oy, ot, op, 0, width, height, state)
    raw = np.frombuffer(buf, np.uint8)
    h = raw[start : start + 12].view(np.uint16)
    sec = np.int64(np.int32(np.uint32(h[2]) | (np.uint32(h[3]) << 16)))
    nsec = np.int64(h[4]) | (np.int64(h[5]) << 16)
    _put(ox, oy, ot, op, 0, h[0], h[1], sec * _NS_PER_S + nsec, raw[start + 12] != 0)
    h = raw[start - 2 : start + 12 + 16 * (n - 1)].view(np.uint16)  # ends at the last event's nsec
    pol = raw[start + 12 :]
    for i in range(1, n):
        j = 8 * i
        sec = np.int64(np.int32(np.uint32(h[j + 3]) | (np.uint32(h[j + 4]) << 16)))
        nsec = np.int64(h[j + 5]) | (np.int64(h[j + 6]) << 16)
        _put(ox, oy, ot, op, i, h[j], h[j + 1], sec * _NS_PER_S + nsec, pol[16 * i] != 0)
    return _finish(ox, oy, ot, op, n, width, height, state)


#: scan name -> pure-Python source of the kernel (compiled on demand by :func:`compile_scan`)
SCANS = {
    "evt3": _scan_evt3,
    "libcaer_cmp": _scan_libcaer_cmp,
    "libcaer": _scan_libcaer,
    "mono": _scan_mono,
    "dvs": _scan_dvs,
}


def _signatures() -> list:
    array = types.Array
    tail = (types.int64,) * 5 + (array(types.int64, 1, "C"), array(types.uint8, 1, "C"), types.int64)
    bufs = (types.Bytes(types.uint8, 1, "C", readonly=True), array(types.uint8, 1, "C", readonly=True))
    return [types.int64(buf, *tail) for buf in bufs]


def compile_scan(name: str):  # -> numba Dispatcher
    """The compiled scan ``name`` (loaded from the disk cache when it is there), for ``bytes`` and uint8 arrays."""
    return njit(_signatures(), **_opts)(SCANS[name])

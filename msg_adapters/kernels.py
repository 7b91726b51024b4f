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
  when they might not fit (``state[OUT]`` then holds the slots that make the
  next call fit) or :data:`BAD_WORD` for a malformed payload (``state[OUT]``
  holds the word or event index, ``state[OUT + 1]`` the offending value).
* ``state`` holds the decoder's carried fields (``state[:OUT]``, named in the
  decoder modules), two result slots and, from :data:`REGS`, scratch space.
  The carried fields are written back only on success, so a failing packet
  leaves the stream state unchanged.  After a success ``state[OUT + 1]`` holds
  the number of events dropped for lying outside the sensor.

Explicit signatures make the dispatchers compile (or load from the disk cache)
when :func:`compile_scan` runs, never on a live message; a call with other
argument types raises instead of compiling.  Only the scans are cached, under
a name that carries a digest of every source they are built from
(:data:`SOURCE_DIGEST`): numba's own cache key covers this file's text alone,
not the format constants read from the decoder modules.
"""

from __future__ import annotations

import hashlib
import logging
import sys
import types as pytypes
from pathlib import Path

import numpy as np
from llvmlite import ir
from numba import carray, njit, types
from numba.extending import intrinsic

from msg_adapters import backend, evt3, libcaer, libcaer_cmp, mono
from msg_adapters.backend import BAD_WORD, EVENT_BYTES, NEED_SPACE, OUT, REGS

__all__ = ["SCANS", "SOURCE_DIGEST", "compile_scan", "entry_points", "prune_cache"]

log = logging.getLogger("msg_adapters")

#: every module whose text or constants end up in the compiled scans (this one included)
SOURCES = (sys.modules[__name__], backend, evt3, libcaer, libcaer_cmp, mono)
#: part of each cached scan's name: a changed source gives new cache files instead of stale code
SOURCE_DIGEST = hashlib.sha256(b"".join(Path(m.__file__).read_bytes() for m in SOURCES)).hexdigest()[:16]

_COORD = evt3.COORD_MASK  # 11-bit coordinates in both token formats
_NS_PER_US = 1000
_NS_PER_S = 1_000_000_000
_ROLL = 1 << evt3.ROLLOVER_SHIFT
#: output slots the token scans ask for beyond one per word: a vector word writes 12 candidate slots
_SPARE = 12

# helpers are not cached on their own: they compile into each scan, whose cache key covers them
_opts = {"nogil": True}


@intrinsic
def _pointer(typingctx, address):
    """``void *`` of an integer address, for :func:`numba.carray` (numba has no public cast)."""
    if not isinstance(address, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], ir.IntType(8).as_pointer())

    return types.voidptr(address), codegen


@njit(inline="always", **_opts)
def _view(buf, start: int, count: int, dtype):  # -> 1-D array of dtype
    """``count`` words of ``dtype`` from byte ``start`` of ``buf`` (zero-copy; x86 and arm64 load unaligned
    words natively); the caller keeps them within ``buf``."""
    return carray(_pointer(np.frombuffer(buf, np.uint8).ctypes.data + start), count, dtype)


@njit(inline="always", **_opts)
def _outputs(block, off: int):  # -> (x u16, y u16, t i64, p i8) slots from ``off``
    """The typed regions of an output block (see :class:`msg_adapters.backend.Arena`), from slot ``off``.

    Built with ``carray`` from the block's address: ``ndarray.view`` costs
    about 60 ns a region, a tenth of a small message's budget.  The views
    hold no reference; ``block`` is an argument, alive for the whole call.
    """
    cap = block.shape[0] // EVENT_BYTES
    size = cap - off
    address = block.ctypes.data
    t = carray(_pointer(address + 8 * off), size, np.int64)
    x = carray(_pointer(address + 8 * cap + 2 * off), size, np.uint16)
    y = carray(_pointer(address + 10 * cap + 2 * off), size, np.uint16)
    return x, y, t, carray(_pointer(address + 12 * cap + off), size, np.int8)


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
def _token_events(words, addr: int, v12: int, v8: int) -> int:
    """Events of ``words``: one per ``addr`` word and per set bit of a vector word (for :func:`_vector_fits`)."""
    events = 0
    for i in range(words.shape[0]):
        w = np.int64(words[i])
        c = w >> 12
        events += (c == addr) + (c == v12) * _bits(w & 0xFFF) + (c == v8) * _bits(w & 0xFF)
    return events


@njit(inline="always", **_opts)
def _vector_fits(state, ot, k, words, i: int, addr: int, v12: int, v8: int) -> bool:
    """Whether vector word ``i`` may write its candidate slots from slot ``k``.

    The token scans check the output size once per packet, as one slot per word
    plus :data:`_SPARE`; only a vector word can emit more than one event, so
    only it checks that one slot per remaining word still fits after its
    candidates.  When not, the need is counted exactly (a second pass, taken
    only then), with room for that check to pass at every vector word.
    """
    if np.int64(k) + _SPARE + (words.shape[0] - i - 1) <= ot.shape[0]:
        return True
    state[OUT] = _token_events(words, addr, v12, v8) + words.shape[0] + _SPARE
    return False


@njit(**_opts)
def _finish(ox, oy, ot, op, n: int, width: int, height: int, state) -> int:
    """Drop (never clamp) the events of slots ``:n`` outside the sensor; record the count; return those kept.

    For the word-per-event formats, whose write loops vectorise: the count is a
    branch-free vectorised pass, and the compaction only runs when something is outside.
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


@njit(inline="always", **_opts)
def _evt3_high(high: int, v: int) -> int:
    """TIME_HIGH update with upstream's 24-bit wrap rule (a drop of more than MIN_DISTANCE is a wrap)."""
    if ((high >> 12) & 0xFFF) - v > evt3.ROLLOVER_MIN_DISTANCE:
        high += _ROLL
    return (high & -_ROLL) | (v << 12)


#: evt3 codes handled off the hot path (ADDR_X emits, ADDR_Y and TIME_LOW are plain register writes)
_EVT3_RARE = (1 << evt3.TIME_HIGH) | (1 << evt3.VECT_BASE_X) | (1 << evt3.VECT_12) | (1 << evt3.VECT_8)
_EVT3_RARE |= evt3.UNKNOWN_BITS


def _scan_evt3(buf, start, nbytes, time_base, width, height, state, block, off):
    """evt3 packet: one pass of the state machine; codes validated in the same pass, state written at the end.

    Every word's 12-bit value is stored into a register file indexed by its
    code (``state[REGS + code]``), so ADDR_Y and TIME_LOW cost no branch; the
    ADDR_X event reads y and the time low back from it.  Measured 1.4x faster
    than one branch per code, which LLVM turns into a mispredicting jump table.
    """
    words = _view(buf, start, nbytes >> 1, np.uint16)
    ox, oy, ot, op = _outputs(block, off)  # from here on slots count from 0
    n = words.shape[0]
    if not _fits(state, ot, n + _SPARE):
        return NEED_SPACE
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
    regs = state[REGS:]
    regs[evt3.ADDR_Y] = y
    regs[evt3.TIME_LOW] = low
    k = np.uint64(0)  # unsigned slot index: no negative-index wraparound check on the four stores
    events = 0  # kept and dropped
    bad = False
    for i in range(body.shape[0]):
        w = np.int64(body[i])
        c, v = w >> 12, w & 0xFFF
        regs[c] = v
        if c == evt3.ADDR_X:
            x, y = v & _COORD, regs[evt3.ADDR_Y] & _COORD
            _put(ox, oy, ot, op, k, x, y, (high | regs[evt3.TIME_LOW]) * _NS_PER_US, v >> 11)
            k += np.uint64((x < width) & (y < height))
            events += 1
        elif (_EVT3_RARE >> c) & 1:
            if c == evt3.TIME_HIGH:
                high = _evt3_high(high, v)
            elif c == evt3.VECT_BASE_X:
                base, pol = v & _COORD, v >> 11
            elif c == evt3.VECT_12 or c == evt3.VECT_8:
                if not _vector_fits(state, ot, k, body, i, evt3.ADDR_X, evt3.VECT_12, evt3.VECT_8):
                    return NEED_SPACE
                nbits = 12 if c == evt3.VECT_12 else 8
                y = regs[evt3.ADDR_Y] & _COORD
                y_in = np.uint64(y < height)
                t = (high | regs[evt3.TIME_LOW]) * _NS_PER_US
                for b in range(nbits):  # every bit writes, only set bits inside the sensor advance
                    x = (base + b) & 0xFFFF
                    _put(ox, oy, ot, op, k, x, y, t, pol)
                    k += np.uint64((v >> b) & 1) & y_in & np.uint64(x < width)
                events += _bits(v & ((1 << nbits) - 1))
                base = (base + nbits) & 0xFFFF
            else:
                bad = True
    if bad:
        for i in range(body.shape[0]):
            c = np.int64(body[i]) >> 12
            if (evt3.UNKNOWN_BITS >> c) & 1:
                state[OUT] = first + i
                state[OUT + 1] = c
                return BAD_WORD
    y, low = regs[evt3.ADDR_Y] & _COORD, regs[evt3.TIME_LOW]
    state[0], state[1], state[2], state[3], state[4], state[5] = y, low, high, pol, base, found
    kept = np.int64(k)
    state[OUT + 1] = events - kept
    return kept


def _scan_libcaer_cmp(buf, start, nbytes, time_base, width, height, state, block, off):
    """libcaer_cmp packet: time words restart at 0; x, vector base y and polarity carry over.

    Register file as in :func:`_scan_evt3`: TIME_HIGH, TIME_LOW, ADDR_X and the
    ignored codes 6-15 are plain stores; ADDR_Y emits, reading x and the time
    words back.  Measured 1.5x faster at 10k-event messages than branch-free
    masks for every word, and as fast on driver-like streams.
    """
    words = _view(buf, start, nbytes >> 1, np.uint16)
    ox, oy, ot, op = _outputs(block, off)
    n = words.shape[0]
    if not _fits(state, ot, n + _SPARE):
        return NEED_SPACE
    base, pol = state[1], state[2]
    regs = state[REGS:]
    regs[libcaer_cmp.ADDR_X] = state[0]
    regs[libcaer_cmp.TIME_HIGH] = 0
    regs[libcaer_cmp.TIME_LOW] = 0
    k = np.uint64(0)
    events = 0
    for i in range(n):
        w = np.int64(words[i])
        c, v = w >> 12, w & 0xFFF
        regs[c] = v
        if c == libcaer_cmp.ADDR_Y:
            x, y = regs[libcaer_cmp.ADDR_X] & _COORD, v & _COORD
            us = (regs[libcaer_cmp.TIME_HIGH] << 12) | regs[libcaer_cmp.TIME_LOW]
            _put(ox, oy, ot, op, k, x, y, time_base + us * _NS_PER_US, v >> 11)
            k += np.uint64((x < width) & (y < height))
            events += 1
        elif c == libcaer_cmp.VECT_BASE_Y:
            base, pol = v & _COORD, v >> 11
        elif c == libcaer_cmp.VECT_8:
            if not _vector_fits(state, ot, k, words, i, libcaer_cmp.ADDR_Y, -1, libcaer_cmp.VECT_8):
                return NEED_SPACE
            x = regs[libcaer_cmp.ADDR_X] & _COORD
            x_in = np.uint64(x < width)
            us = (regs[libcaer_cmp.TIME_HIGH] << 12) | regs[libcaer_cmp.TIME_LOW]
            t = time_base + us * _NS_PER_US
            for b in range(8):
                y = (base + b) & 0xFFFF
                _put(ox, oy, ot, op, k, x, y, t, pol)
                k += np.uint64((v >> b) & 1) & x_in & np.uint64(y < height)
            events += _bits(v & 0xFF)
            base = (base + 8) & 0xFFFF
    state[0], state[1], state[2] = regs[libcaer_cmp.ADDR_X] & _COORD, base, pol
    kept = np.int64(k)
    state[OUT + 1] = events - kept
    return kept


def _scan_libcaer(buf, start, nbytes, time_base, width, height, state, block, off):
    """libcaer packet: 8-byte {u32 data, i32 ts}; a ts below the previous one is a 2^31 µs rollover."""
    data = _view(buf, start, nbytes >> 2, np.uint32)
    ts = _view(buf, start, nbytes >> 2, np.int32)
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
    words = _view(buf, start, nbytes >> 2, np.uint32)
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
    h = _view(buf, start, 6, np.uint16)
    sec = np.int64(np.int32(np.uint32(h[2]) | (np.uint32(h[3]) << 16)))
    nsec = np.int64(h[4]) | (np.int64(h[5]) << 16)
    _put(ox, oy, ot, op, 0, h[0], h[1], sec * _NS_PER_S + nsec, raw[start + 12] != 0)
    h = _view(buf, start - 2, 7 + 8 * (n - 1), np.uint16)  # ends at the last event's nsec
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


def _named_for_cache(fn: pytypes.FunctionType) -> pytypes.FunctionType:
    """A copy of ``fn`` whose qualified name carries :data:`SOURCE_DIGEST` (numba names cache files after it)."""
    copy = pytypes.FunctionType(fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)
    copy.__qualname__ = f"{fn.__qualname__}_{SOURCE_DIGEST}"
    return copy


def compile_scan(name: str, cache: bool = True):  # -> numba Dispatcher
    """The compiled scan ``name`` (loaded from the disk cache when it is there), for ``bytes`` and uint8 arrays.

    Without a writable cache directory (numba then refuses ``cache=True``) the
    scan compiles in memory, with one warning per process.
    """
    fn = _named_for_cache(SCANS[name])
    dispatcher = None
    if cache:
        try:
            dispatcher = njit(cache=True, **_opts)(fn)
        except RuntimeError as err:  # "cannot cache function ...: no locator available"
            _warn_uncached(str(err))
    if dispatcher is None:
        dispatcher = njit(**_opts)(fn)
    for signature in _signatures():
        dispatcher.compile(signature)
    dispatcher.disable_compile()
    return dispatcher


def entry_points(dispatcher) -> tuple:  # -> (on bytes, on uint8 arrays)
    """The entry points of a compiled scan's two overloads (see :class:`msg_adapters.backend.Scan`)."""
    on_bytes, on_array = (dispatcher.overloads[args].entry_point for args in dispatcher.signatures)
    return on_bytes, on_array


_warned: list[str] = []


def _warn_uncached(reason: str) -> None:
    if not _warned:
        _warned.append(reason)
        log.warning("msg_adapters: numba cannot cache the compiled scans (%s); compiling them in memory", reason)


def cache_files(dispatcher) -> tuple[Path | None, str]:
    """(directory, file name prefix) of a compiled scan's cache files; directory None when it is not cached.

    Reads numba's cache object (``_cache``), which has no public accessor.
    """
    path = getattr(getattr(dispatcher, "_cache", None), "_cache_path", None)
    return (Path(path) if path else None), f"{Path(__file__).stem}.{dispatcher.py_func.__qualname__}-"


def prune_cache(dispatchers) -> list[Path]:
    """Remove the cache files of this module that none of ``dispatchers`` uses; returns them.

    Every source change leaves the previous digest's files behind (and older
    versions cached helpers and line-numbered names of their own).
    """
    keep: dict[Path, list[str]] = {}
    for dispatcher in dispatchers:
        folder, prefix = cache_files(dispatcher)
        if folder is not None:
            keep.setdefault(folder, []).append(prefix)
    removed = []
    stem = Path(__file__).stem + "."
    for folder, prefixes in keep.items():
        for path in folder.glob(stem + "*.nb[ic]"):
            if not path.name.startswith(tuple(prefixes)):
                path.unlink(missing_ok=True)
                removed.append(path)
    return removed

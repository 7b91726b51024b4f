"""Vectorised helpers for the 16-bit token streams of ``evt3`` and ``libcaer_cmp``.

Both formats are little state machines (set y, set time, emit x, ...).  Instead
of a per-token loop, every "current value" is recovered with a running count:
the value in force at token ``i`` is the ``count_i``-th value of that kind,
where ``count`` is the cumulative sum of the kind's mask, and index 0 holds the
value carried over from the previous packet.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np

from msg_adapters.payload import PayloadDecoderBase, require_whole

__all__ = [
    "TokenDecoderBase",
    "as_words",
    "changed",
    "codes",
    "counts_at",
    "emit_order",
    "in_chunks",
    "interleave",
    "last_or",
    "last_value",
    "lookup",
    "running_count",
    "scan",
    "select",
    "sign",
    "table",
    "take_in_range",
    "vector_events",
]

CODE_SHIFT = 12
PAYLOAD_MASK = 0x0FFF


#: words decoded per step: keeps every per-word temporary cache-resident on large packets
CHUNK_WORDS = 1 << 18


def in_chunks(
    words: np.ndarray,
    decode_words: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, ...]],
    code: np.ndarray | None = None,
) -> tuple[np.ndarray, ...]:
    """Run a stateful ``decode_words(code, words)`` over consecutive chunks of 16-bit ``words``; concatenate.

    Codes are split per chunk, so each part of the payload is read once into
    cache; ``code`` may be passed when the caller already computed it for the
    whole packet (for validation).  The decoders mask the 12-bit payloads only
    of the words they pick, which saves a pass over every word.
    """
    n = int(words.shape[0])
    parts = []
    for i in range(0, max(n, 1), CHUNK_WORDS):
        chunk = words[i : i + CHUNK_WORDS]
        chunk_code = codes(chunk) if code is None else code[i : i + CHUNK_WORDS]
        parts.append(decode_words(chunk_code, chunk))
    if len(parts) == 1:
        return parts[0]
    return tuple(np.concatenate(column) for column in zip(*parts, strict=True))


class TokenDecoderBase(PayloadDecoderBase):
    """Base of the 16-bit token decoders (evt3, libcaer_cmp): payloads are whole 16-bit words."""

    UNIT = WORD = 2
    UNIT_NAME = "16-bit words"


def as_words(payload: np.ndarray, big_endian: bool, what: str) -> np.ndarray:
    """The 16-bit words of ``payload`` (uint8 bytes) in host order (big-endian payloads are swapped once)."""
    require_whole(payload, TokenDecoderBase.UNIT, what, TokenDecoderBase.UNIT_NAME)
    if big_endian:
        return payload.view(">u2").astype(np.uint16)
    return payload.view("<u2")


def codes(words: np.ndarray) -> np.ndarray:
    """The 4-bit code (bits 12-15) of each word, as uint8."""
    return (words >> CODE_SHIFT).astype(np.uint8)


def running_count(mask: np.ndarray) -> np.ndarray:
    """Inclusive running count of a bool mask (int32; a chunk holds far fewer than 2^31 words)."""
    return np.cumsum(mask, dtype=np.int32)


def scan(values: np.ndarray) -> np.ndarray:
    """Inclusive prefix sum of an int64 array: the decoders' one sequential step.

    numpy's accumulate is latency-bound (about 2 ns per element); torch's CPU
    cumsum is several times faster, so it is used when torch is installed.
    """
    cumsum = _torch_cumsum()
    return np.cumsum(values) if cumsum is None else cumsum(values)


@functools.cache
def _torch_cumsum() -> Callable[[np.ndarray], np.ndarray] | None:
    try:
        import torch
    except ImportError:
        return None

    def cumsum(values: np.ndarray) -> np.ndarray:
        return torch.cumsum(torch.from_numpy(values), 0).numpy()

    return cumsum


_COUNT_BITS = 21  # 3 counts per int64; CHUNK_WORDS < 2^21
_COUNT_FIELD = (1 << _COUNT_BITS) - 1


@functools.cache
def _count_lut(kinds: tuple[int, ...]) -> np.ndarray:
    """Per 8-bit code, the packed int64 increment of :func:`counts_at` (cached: built once per decoder kind set)."""
    lut = np.zeros(256, np.int64)
    for i, kind in enumerate(kinds):
        lut[kind] += 1 << (_COUNT_BITS * i)
    lut.flags.writeable = False
    return lut


def counts_at(code: np.ndarray, kinds: tuple[int, ...], at: np.ndarray) -> list[np.ndarray]:
    """Inclusive running count of each code in ``kinds`` (at most 3) at positions ``at``.

    The scan is sequential and runs over every word, so the counts of all kinds
    are packed into one int64 per word (21 bits each) and accumulated in a single cumsum.
    ``code`` must be at most :data:`CHUNK_WORDS` long.  The last field needs no
    mask (the counts are non-negative), which saves a pass per event.
    """
    packed = take_in_range(scan(take_in_range(_count_lut(kinds), code)), at)
    last = len(kinds) - 1
    counts = [packed & _COUNT_FIELD] if last else []
    counts += [(packed >> (_COUNT_BITS * i)) & _COUNT_FIELD for i in range(1, last)]
    counts.append(packed >> (_COUNT_BITS * last) if last else packed)
    return counts


def table(initial: int, values: np.ndarray) -> np.ndarray:
    """``[initial, *values]`` in the dtype of ``values``: entry ``k`` is the value in force after the k-th token.

    Indexed with a running count from :func:`counts_at`, entry 0 is the value
    carried over from the previous packet or chunk.
    """
    out = np.empty(values.shape[0] + 1, values.dtype)
    out[0] = initial
    out[1:] = values
    return out


def sign(words: np.ndarray, bit: int) -> np.ndarray:
    """Polarity ±1 (int8) from bit ``bit`` (>= 1) of each word: ``((w >> (bit - 1)) & 2) - 1``.

    The int8 cast happens inside the last pass, so no separate conversion pass is needed.
    """
    return np.subtract((words >> (bit - 1)) & 2, 1, dtype=np.int8, casting="unsafe")


def take_in_range(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``values[index]`` for indices in range by construction (running counts into a :func:`table`, positions).

    ``mode="wrap"`` skips numpy's raising bounds check, which costs about a
    fifth of each gather; in-range indices give the same result in every mode.
    """
    return values.take(index, mode="wrap")


def select(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``values[mask]`` as ``nonzero`` plus an unchecked gather, a little cheaper than ``compress``."""
    return take_in_range(values, mask.nonzero()[0])


def lookup(count: np.ndarray, values: np.ndarray, initial: int) -> np.ndarray:
    """The ``count``-th of ``values`` (1-based), or ``initial`` where ``count`` is 0."""
    table = np.empty(values.shape[0] + 1, np.int64)
    table[0] = initial
    table[1:] = values
    return table[count]


def last_value(mask: np.ndarray, values: np.ndarray, initial: int, at: np.ndarray) -> np.ndarray:
    """Value of the last ``mask`` token at or before each position ``at`` (``initial`` if none).

    ``values`` holds one value per set entry of ``mask``, in token order.
    """
    return lookup(running_count(mask)[at], values, initial)


def vector_events(masks: np.ndarray, nbits: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Set bits of ``masks`` (M,) in emission order (row-major).

    Returns ``(row, bit, rank, count)``: per event its vector token ``row``, its
    ``bit`` (coordinate offset from the base) and ``rank`` among the events of
    its token; per token the number of events ``count``.
    """
    bits = ((masks[:, None].astype(np.uint16) >> np.arange(nbits, dtype=np.uint16)) & 1).astype(bool)
    rank = np.cumsum(bits, axis=1, dtype=np.intp)
    row, bit = np.nonzero(bits)
    return row, bit, rank[row, bit] - 1, rank[:, -1]


def emit_order(
    single_pos: np.ndarray,
    vector_pos: np.ndarray,
    vector_count: np.ndarray,
    row: np.ndarray,
    rank: np.ndarray,
    n_tokens: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Output slots of single events and of vector events so that all follow token order.

    ``single_pos``: token positions of one-event tokens; ``vector_pos`` and
    ``vector_count``: position and event count of each vector token; ``row``
    and ``rank`` per vector event, from :func:`vector_events`.
    """
    per_token = np.zeros(n_tokens, np.intp)
    per_token[single_pos] = 1
    per_token[vector_pos] = vector_count
    start = np.cumsum(per_token) - per_token
    return start[single_pos], start[vector_pos][row] + rank


def merge_events(
    val: np.ndarray,
    single: np.ndarray,
    vpos: np.ndarray,
    masks: np.ndarray,
    nbits: int,
    base: np.ndarray,
    vpol: np.ndarray,
    layout: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(token, coordinate u16, polarity i8) of one-event and vector tokens together, in token order.

    ``single``: positions of one-event tokens, whose payload ``val`` holds the
    coordinate and polarity bit given by ``layout = (coord_mask, polarity_bit)``;
    ``vpos``, ``masks`` (``nbits`` wide), ``base`` and ``vpol``: position, valid-bit
    mask, base coordinate and polarity (0/1) of each vector token.
    """
    coord_mask, polarity_bit = layout
    row, bit, rank, count = vector_events(masks, nbits)
    slot_s, slot_v = emit_order(single, vpos, count, row, rank, int(val.shape[0]))
    token = np.empty(slot_s.size + slot_v.size, np.intp)
    coord = np.empty(token.size, np.uint16)  # wraps like upstream's uint16 base
    p = np.empty(token.size, np.int8)
    words = np.take(val, single)
    token[slot_s], token[slot_v] = single, vpos[row]
    coord[slot_s], coord[slot_v] = words & coord_mask, base[row] + bit
    p[slot_s], p[slot_v] = sign(words, polarity_bit), 2 * vpol[row] - 1
    return token, coord, p


def last_or(values: np.ndarray, default: int) -> int:
    """Last entry of ``values`` as int, or ``default`` when empty (end-of-packet decoder state)."""
    return int(values[-1]) if values.size else default


def changed(values: np.ndarray) -> np.ndarray:
    """Per event: whether ``values`` differs from the previous event's (always True for the first)."""
    flags = np.ones(values.shape[0], bool)
    flags[1:] = values[1:] != values[:-1]
    return flags


def interleave(prefix: list[tuple[np.ndarray, np.ndarray]], final: np.ndarray, big_endian: bool) -> bytes:
    """Encoder side: per event, the ``prefix`` words whose flag is set (in list order), then its ``final`` word.

    ``prefix`` holds ``(flags, words)`` pairs of (N,) arrays; returns the packed 16-bit stream.
    """
    counts = np.ones(final.shape[0], np.intp)
    for flags, _ in prefix:
        counts += flags
    pos = np.cumsum(counts) - counts
    out = np.empty(int(counts.sum()), np.uint16)
    for flags, words in prefix:
        out[pos[flags]] = words[flags]
        pos += flags
    out[pos] = final
    return out.astype(">u2" if big_endian else "<u2").tobytes()

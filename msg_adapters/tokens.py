"""Vectorised helpers for the 16-bit token streams of ``evt3`` and ``libcaer_cmp``.

Both formats are little state machines (set y, set time, emit x, ...).  Instead
of a per-token loop, every "current value" is recovered with a running count:
the value in force at token ``i`` is the ``count_i``-th value of that kind,
where ``count`` is the cumulative sum of the kind's mask, and index 0 holds the
value carried over from the previous packet.
"""

from __future__ import annotations

import numpy as np

from e2depth_ros.errors import DecodeError

__all__ = ["emit_order", "last_value", "split_tokens", "vector_events"]

CODE_SHIFT = 12
PAYLOAD_MASK = 0x0FFF


def split_tokens(payload: np.ndarray, big_endian: bool, what: str) -> tuple[np.ndarray, np.ndarray]:
    """(code, 12-bit payload) per 16-bit word of ``payload`` (uint8 bytes)."""
    if payload.shape[0] % 2:
        msg = f"{what}: payload of {payload.shape[0]} bytes is not a whole number of 16-bit words"
        raise DecodeError(msg)
    words = payload.view(">u2" if big_endian else "<u2")
    return (words >> CODE_SHIFT).astype(np.uint8), words & PAYLOAD_MASK


def last_value(mask: np.ndarray, values: np.ndarray, initial: int, at: np.ndarray) -> np.ndarray:
    """Value of the last ``mask`` token at or before each position ``at`` (``initial`` if none).

    ``values`` holds one value per set entry of ``mask``, in token order.
    """
    count = np.cumsum(mask, dtype=np.intp)
    table = np.empty(values.shape[0] + 1, np.int64)
    table[0] = initial
    table[1:] = values
    return table[count[at]]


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

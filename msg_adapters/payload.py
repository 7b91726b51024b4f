"""Common base of the per-encoding payload decoders (``DECODERS`` values): compiled scan or numpy fallback."""

from __future__ import annotations

import numpy as np

from e2depth_ros.errors import DecodeError
from msg_adapters import backend
from msg_adapters.cdr import as_buffer
from msg_adapters.geometry import in_sensor

__all__ = ["PayloadDecoderBase", "require_whole", "state_field"]


def require_whole(payload: np.ndarray, size: int, encoding: str, unit: str) -> None:
    """Raise unless ``payload`` (uint8 bytes) holds a whole number of ``size``-byte units."""
    if payload.shape[0] % size:
        raise _not_whole(payload.shape[0], encoding, unit)


def _not_whole(nbytes: int, encoding: str, unit: str) -> DecodeError:
    return DecodeError(f"{encoding}: payload of {nbytes} bytes is not a whole number of {unit}")


def state_field(index: int) -> property:
    """An int attribute kept in ``self.state[index]``: the array the compiled scan reads and updates in place."""

    def get(self: PayloadDecoderBase) -> int:
        return int(self.state[index])

    def put(self: PayloadDecoderBase, value: int) -> None:
        self.state[index] = value

    return property(get, put)


class PayloadDecoderBase:
    """One stream's decoder: :meth:`decode_events` gives ``(x, y, t ns, p ±1, dropped)`` of one payload.

    The compiled scan named :attr:`ENCODING` runs when numba is available (chosen
    at construction), else the numpy :meth:`decode`.  Both read and update the
    same carried state, ``self.state`` (named through :func:`state_field`), so a
    stream may switch between them.  Stateful encodings override :meth:`reset`.
    """

    ENCODING = ""
    #: bytes per word or event, and its name in the "not a whole number of ..." error
    UNIT = 1
    UNIT_NAME = "bytes"
    #: payload words are swapped to little endian for the scan in units of this many bytes
    WORD = 1

    def __init__(self, compiled: bool | None = None, block_events: int | None = None) -> None:
        """``compiled``: use the compiled scan (default: whenever numba runs, see :func:`backend.enabled`);
        ``block_events``: the size of its output blocks (:class:`backend.Arena`)."""
        self.state = np.zeros(backend.STATE_SIZE, np.int64)
        self.reset()
        use = backend.enabled() if compiled is None else compiled
        self._scan = backend.scan(self.ENCODING) if use else None
        self._arena = backend.Arena(block_events)

    def reset(self) -> None:
        """Nothing carried between packets by default."""

    def decode(
        self, payload: np.ndarray, time_base: int, big_endian: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """numpy path: (x, y, t int64 ns, p ±1) of one packet's ``payload`` (uint8 bytes), before the geometry check."""
        raise NotImplementedError

    def bad_word(self, index: int, value: int, count: int) -> DecodeError:
        """The error for a malformed word or event ``index`` of ``count`` (shared by both paths)."""
        return DecodeError(f"{self.ENCODING}: malformed word {index} of {count} (value {value})")

    def decode_events(
        self,
        buf: bytes | np.ndarray,
        start: int,
        nbytes: int,
        time_base: int,
        big_endian: bool,
        width: int,
        height: int,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
        """(x, y, t, p, dropped) of the payload ``buf[start : start + nbytes]``, events outside the sensor removed.

        Raises DecodeError for a malformed payload and then leaves the stream state unchanged.
        """
        scan = self._scan
        if scan is None or big_endian or nbytes % self.UNIT:
            return self._decode_other(buf, start, nbytes, time_base, big_endian, width, height)
        out = backend.run_scan(scan, self._arena, self.state, buf, start, nbytes, time_base, width, height)
        if out is None:
            raise self.bad_word(int(self.state[backend.OUT]), int(self.state[backend.OUT + 1]), nbytes // self.UNIT)
        return out

    def _decode_other(
        self,
        buf: bytes | np.ndarray,
        start: int,
        nbytes: int,
        time_base: int,
        big_endian: bool,
        width: int,
        height: int,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
        """:meth:`decode_events` off its fast path: a partial unit, the numpy decoder, or big-endian words."""
        if nbytes % self.UNIT:
            raise _not_whole(nbytes, self.ENCODING, self.UNIT_NAME)
        if self._scan is None:
            x, y, t, p = self.decode(as_buffer(buf)[start : start + nbytes], time_base, big_endian)
            return in_sensor(x, y, t, p, width, height)
        order = f"u{self.WORD}"
        words = as_buffer(buf)[start : start + nbytes].view(">" + order).astype("<" + order).view(np.uint8)
        return self.decode_events(words, 0, nbytes, time_base, False, width, height)

"""Common base of the per-encoding payload decoders (``DECODERS`` values)."""

from __future__ import annotations

import numpy as np

from e2depth_ros.errors import DecodeError

__all__ = ["PayloadDecoderBase", "require_whole"]


def require_whole(payload: np.ndarray, size: int, encoding: str, unit: str) -> None:
    """Raise unless ``payload`` (uint8 bytes) holds a whole number of ``size``-byte units."""
    if payload.shape[0] % size:
        msg = f"{encoding}: payload of {payload.shape[0]} bytes is not a whole number of {unit}"
        raise DecodeError(msg)


class PayloadDecoderBase:
    """One stream's decoder: ``decode(payload, time_base, big_endian) -> (x, y, t ns, p ±1)``.

    Stateful encodings override :meth:`reset` to clear what they carry
    between packets; it also runs on construction.
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Nothing carried between packets by default."""

    def decode(
        self, payload: np.ndarray, time_base: int, big_endian: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, t int64 ns, p ±1) of one packet's ``payload`` (uint8 bytes), before the geometry check."""
        raise NotImplementedError

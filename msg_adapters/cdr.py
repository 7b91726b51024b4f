"""Bounds-checked CDR (XCDR1, "plain CDR") reading and writing of message envelopes.

Only the scalar header fields of a message go through this module; the event
arrays are then wrapped zero-copy with numpy by the format modules.  Alignment
is relative to the payload start, i.e. byte 4 after the encapsulation header,
and every primitive aligns to its own size (8 for u64, XCDR1).  Every read
checks the remaining length first, so a truncated buffer or a lying length
raises :class:`~e2depth_ros.errors.DecodeError` instead of over-reading.
"""

from __future__ import annotations

import struct

import numpy as np

from e2depth_ros.errors import DecodeError

__all__ = [
    "CDR_BE",
    "CDR_LE",
    "ENCAPSULATION_SIZE",
    "NS_PER_S",
    "CdrReader",
    "CdrWriter",
    "Layout",
    "as_buffer",
    "fast_header",
    "layout_prefix",
    "split_stamp",
]

#: encapsulation identifiers (first two bytes, big-endian): plain CDR big / little endian
CDR_BE = 0x0000
CDR_LE = 0x0001
ENCAPSULATION_SIZE = 4
NS_PER_S = 1_000_000_000


#: compiled scalar formats per byte order (``struct.unpack_from`` with a format string re-parses its cache key)
_FORMATS = ("B", "I", "i", "Q", "iI", "II", "III", "QQ")
_LE_STRUCTS = {fmt: struct.Struct("<" + fmt) for fmt in _FORMATS}
_BE_STRUCTS = {fmt: struct.Struct(">" + fmt) for fmt in _FORMATS}
_SIZES = {"B": 1, "I": 4, "i": 4, "Q": 8}


def as_buffer(raw: bytes | bytearray | memoryview | np.ndarray) -> np.ndarray:
    """View ``raw`` as a 1-D uint8 array without copying (contiguous inputs only)."""
    if isinstance(raw, np.ndarray):
        if not raw.flags.c_contiguous:
            msg = f"message buffer must be C-contiguous, got strides {raw.strides}"
            raise DecodeError(msg)
        return raw.reshape(-1).view(np.uint8)
    try:
        return np.frombuffer(raw, dtype=np.uint8)
    except TypeError as err:
        msg = f"message buffer must be bytes-like, got {type(raw).__name__}"
        raise DecodeError(msg) from err


#: little-endian CDR message start: encapsulation id bytes, options, header.stamp, frame_id length
_LE_PREFIX = struct.Struct("<BB2xiII")
_HEADER_END = 16  # where frame_id's bytes start


def fast_header(raw: bytes | np.ndarray) -> tuple[int, str, int] | None:
    """``(stamp_ns, frame_id, offset after frame_id)`` of a little-endian CDR message, or None.

    The per-message fast path: one unpack and one slice instead of the checked
    field-by-field :class:`CdrReader`.  None means "not the plain case" (big
    endian, truncated, an empty or unterminated frame_id, another encapsulation);
    callers then use :class:`CdrReader`, which raises the exact error.
    ``raw`` is ``bytes`` or a uint8 array.
    """
    if len(raw) < _HEADER_END:
        return None
    b0, b1, sec, nsec, length = _LE_PREFIX.unpack_from(raw, 0)
    end = _HEADER_END + length
    if b0 != 0 or b1 != CDR_LE or length == 0 or end > len(raw) or raw[end - 1] != 0:
        return None
    return sec * NS_PER_S + nsec, bytes(raw[_HEADER_END : end - 1]).decode("utf-8", errors="replace"), end


def layout_prefix(frame_id_end: int) -> tuple[tuple[int, int], str, int]:
    """For a :class:`Layout` after :func:`fast_header`: (frame_id string range, the format up to the next field,
    that field's 4-aligned offset); the format unpacks the encapsulation id bytes and the stamp."""
    at = frame_id_end + (-frame_id_end & 3)
    return (_HEADER_END - 4, frame_id_end), f"{_LE_PREFIX.format[:-1]}{at - _HEADER_END + 4}x", at


class Layout:
    """The byte layout of a stream's little-endian messages, learnt from one of them.

    Why: while a stream's strings (frame_id, encoding) repeat byte for byte,
    every header field sits at the same offset, so a header is read with one
    comparison per string and one precompiled unpack, about a quarter of the
    cost of :func:`fast_header` and the field unpacks after it.

    Subclasses give :meth:`find` (the fast-path header of a message and what
    their ``__init__`` needs to learn from it) and :meth:`header` (the header
    from the unpacked fields, or None when they are not the plain case; or
    override :meth:`read` as a whole), and
    call :meth:`_learn` with the ``strings``, (start, end) byte ranges of
    ``raw`` that must match (each u32 length included), the ``fmt`` that
    unpacks the fields from byte 0 (``struct`` pad bytes over the strings) and
    ``size``, the smallest valid message (the payload start).
    """

    __slots__ = ("_strings", "_struct", "size")

    def _learn(self, raw: bytes, strings: tuple[tuple[int, int], ...], fmt: str, size: int) -> None:
        self._strings = tuple((start, raw[start:end]) for start, end in strings)
        self._struct = struct.Struct(fmt)
        self.size = size

    @staticmethod
    def find(raw: bytes) -> tuple | None:
        raise NotImplementedError

    def header(self, fields: tuple, raw: bytes) -> tuple | None:
        raise NotImplementedError

    @classmethod
    def learn(cls, raw: bytes) -> Layout | None:
        """The layout of ``raw``, or None when it is not the plain little-endian case."""
        found = cls.find(raw)
        return None if found is None else cls(raw, *found)

    def read(self, raw: bytes) -> tuple | None:
        """The header of ``raw`` (bytes) when it has this layout (same strings, plain case), else None."""
        if len(raw) < self.size:
            return None
        for start, string in self._strings:
            if not raw.startswith(string, start):
                return None
        return self.header(self._struct.unpack_from(raw), raw)


def split_stamp(stamp_ns: int) -> tuple[int, int]:
    """``builtin_interfaces/Time`` (sec, nanosec) of an int ns stamp (floor division)."""
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    if not -(2**31) <= sec < 2**31:
        msg = f"stamp {stamp_ns} ns does not fit builtin_interfaces/Time (int32 seconds)"
        raise ValueError(msg)
    return sec, nsec


class CdrReader:
    """Sequential reader over one serialized message.

    ``what`` names the message type in error messages.  ``pos`` is the absolute
    byte offset of the next field; :meth:`align` rounds it up relative to the
    payload start.
    """

    def __init__(self, raw: bytes | bytearray | memoryview | np.ndarray, what: str) -> None:
        self.buf = as_buffer(raw)
        # scalars and strings are read through a memoryview: far cheaper per field than numpy indexing
        self._mem = memoryview(self.buf)
        self.what = what
        self.size = int(self.buf.shape[0])
        if self.size < ENCAPSULATION_SIZE:
            msg = f"{what}: {self.size} bytes is shorter than the 4-byte CDR encapsulation header"
            raise DecodeError(msg)
        kind = (self._mem[0] << 8) | self._mem[1]
        if kind not in (CDR_BE, CDR_LE):
            msg = f"{what}: unsupported CDR encapsulation 0x{kind:04x} (only plain CDR_LE/CDR_BE)"
            raise DecodeError(msg)
        self.little = kind == CDR_LE
        self.order = "<" if self.little else ">"
        self._structs = _LE_STRUCTS if self.little else _BE_STRUCTS
        self.pos = ENCAPSULATION_SIZE

    @property
    def remaining(self) -> int:
        return self.size - self.pos

    def align(self, n: int) -> None:
        rel = self.pos - ENCAPSULATION_SIZE
        self.pos += -rel % n
        self.need(0)

    def need(self, n: int, field: str = "field") -> None:
        """Raise unless ``n`` more bytes are available at ``pos``."""
        if n < 0 or self.pos + n > self.size:
            msg = (
                f"{self.what}: truncated at byte {self.pos} reading {field}: "
                f"needs {n} bytes, {max(self.size - self.pos, 0)} left of {self.size}"
            )
            raise DecodeError(msg)

    def _scalar(self, fmt: str, size: int, field: str) -> int:
        self.align(size)
        self.need(size, field)
        (value,) = self._structs[fmt].unpack_from(self._mem, self.pos)
        self.pos += size
        return value

    def scalars(self, fmt: str, fields: tuple[str, ...]) -> tuple[int, ...]:
        """Consecutive scalars of one size (e.g. ``"II"``) in a single unpack, the per-field cost of a header.

        Same-size fields need no padding between them.  When the buffer is too
        short, the fields are read one by one, so the error names the exact field.
        """
        size = _SIZES[fmt[0]]
        self.align(size)
        total = size * len(fmt)
        if self.pos + total > self.size:
            return tuple(self._scalar(code, size, field) for code, field in zip(fmt, fields, strict=True))
        values = self._structs[fmt].unpack_from(self._mem, self.pos)
        self.pos += total
        return values

    def u8(self, field: str = "u8") -> int:
        return self._scalar("B", 1, field)

    def u32(self, field: str = "u32") -> int:
        return self._scalar("I", 4, field)

    def i32(self, field: str = "i32") -> int:
        return self._scalar("i", 4, field)

    def u64(self, field: str = "u64") -> int:
        return self._scalar("Q", 8, field)

    def string(self, field: str = "string") -> str:
        """A CDR string: u32 length including the NUL, the bytes, the NUL."""
        length = self.u32(f"{field} length")
        self.need(length, field)
        data = bytes(self._mem[self.pos : self.pos + length])
        self.pos += length
        if length and data[-1] != 0:
            msg = f"{self.what}: {field} of length {length} is not NUL-terminated (lying length?)"
            raise DecodeError(msg)
        return data[:-1].decode("utf-8", errors="replace")

    def stamp_ns(self) -> int:
        sec, nsec = self.scalars("iI", ("header.stamp.sec", "header.stamp.nanosec"))
        return sec * NS_PER_S + nsec

    def header(self) -> tuple[int, str]:
        """``std_msgs/Header`` as (stamp in ns, frame_id)."""
        stamp = self.stamp_ns()
        return stamp, self.string("header.frame_id")

    def sequence_length(self, field: str, item_size: int) -> int:
        """u32 element count of a sequence, checked against the bytes left (``item_size`` bytes each)."""
        count = self.u32(f"{field} count")
        if count * item_size > self.remaining:
            msg = (
                f"{self.what}: {field} count {count} needs {count * item_size} bytes, "
                f"only {self.remaining} left (truncated buffer or lying count)"
            )
            raise DecodeError(msg)
        return count


class CdrWriter:
    """Builds one little-endian (or big-endian) CDR message with its encapsulation header."""

    def __init__(self, little_endian: bool = True) -> None:
        self.order = "<" if little_endian else ">"
        self.parts: list[bytes] = [bytes([0, CDR_LE if little_endian else CDR_BE, 0, 0])]
        self.size = 0  # payload bytes written so far (alignment is relative to the payload)

    def _put(self, data: bytes) -> None:
        self.parts.append(data)
        self.size += len(data)

    def align(self, n: int) -> None:
        pad = -self.size % n
        if pad:
            self._put(bytes(pad))

    def _scalar(self, fmt: str, size: int, value: int) -> None:
        self.align(size)
        self._put(struct.pack(self.order + fmt, value))

    def u8(self, value: int) -> None:
        self._scalar("B", 1, value)

    def u32(self, value: int) -> None:
        self._scalar("I", 4, value)

    def i32(self, value: int) -> None:
        self._scalar("i", 4, value)

    def u64(self, value: int) -> None:
        self._scalar("Q", 8, value)

    def string(self, value: str) -> None:
        data = value.encode("utf-8") + b"\0"
        self.u32(len(data))
        self._put(data)

    def header(self, stamp_ns: int, frame_id: str) -> None:
        sec, nsec = split_stamp(stamp_ns)
        self.i32(sec)
        self.u32(nsec)
        self.string(frame_id)

    def raw(self, data: bytes) -> None:
        """Append bytes verbatim (the caller has aligned them)."""
        self._put(data)

    def getvalue(self) -> bytes:
        return b"".join(self.parts)

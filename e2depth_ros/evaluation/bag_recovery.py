"""Read mcap recordings whose writer was killed: no summary, no footer, cut at any byte.

rosbags (and ``ros2 bag``) need the footer to open an mcap file ("File end magic is
invalid"), so a recorder killed mid-run left a file nothing here could read.  The
format is a plain sequence of ``opcode u8, length u64, body`` records, so the data
section can be walked from the start up to the last complete record, chunks included:
a chunk that was only partly written still gives every message record that lies
complete in its readable prefix (uncompressed, or the decodable prefix of a zstd/lz4
stream).  :func:`open_reader` tries rosbags' ``AnyReader`` first and falls back to
:class:`RecoveredMcapReader` only for files that start like a ROS 2 mcap, logging one
warning per file with what was recovered; anything else keeps rosbags' error.

The recovered reader offers the part of ``AnyReader``'s interface the bag users here
need (``connections``, ``messages``, ``deserialize``, ``typestore``, start/end time).
It reads the file twice (a metadata scan at open, then the messages), which is the
price of having no index.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from e2depth_ros.errors import BagError

__all__ = ["RecoveredMcapReader", "Recovery", "open_reader", "scan_mcap"]

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_DATA_END = 1, 2, 3, 4, 5, 6, 0x0F
_REC_HEAD = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQI")  # start time, end time, uncompressed size, uncompressed crc
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")

#: (path, size, mtime_ns) of files already reported: one warning per recording and process
_warned: set[tuple[str, int, int]] = set()


@dataclass(frozen=True, slots=True)
class _Schema:
    id: int
    name: str
    encoding: str
    data: str


@dataclass(frozen=True, slots=True)
class _Channel:
    id: int
    schema_id: int
    topic: str
    encoding: str
    metadata: bytes


@dataclass
class Recovery:
    """What a scan of one mcap file found; ``complete`` when it reached the end of the data section."""

    path: Path
    size: int
    schemas: dict[int, _Schema] = field(default_factory=dict)
    channels: dict[int, _Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    first_ns: int | None = None
    last_ns: int | None = None
    end: int = 0  #: file offset just after the last top-level record read in full
    complete: bool = False  #: the data section ended properly (a DataEnd or Footer record)
    intact: bool = False  #: the file ends with the closing mcap magic
    reason: str = ""

    @property
    def messages(self) -> int:
        return sum(self.counts.values())

    @property
    def seconds(self) -> float:
        return 0.0 if self.first_ns is None else (self.last_ns - self.first_ns) / 1e9

    def describe(self) -> str:
        return (
            f"bag {str(self.path)!r} is truncated ({self.reason}; its writer was probably killed): "
            f"recovered {self.messages} complete messages, {self.seconds:.3f} s of recording"
        )


def _string(buf: memoryview, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise struct.error("string runs past its record")
    return str(buf[pos + 4 : end], "utf-8"), end


def _schema(body: memoryview) -> _Schema:
    (sid,) = _U16.unpack_from(body, 0)
    name, pos = _string(body, 2)
    encoding, pos = _string(body, pos)
    data, _ = _string(body, pos)
    return _Schema(sid, name, encoding, data)


def _channel(body: memoryview) -> _Channel:
    cid, schema_id = struct.unpack_from("<HH", body, 0)
    topic, pos = _string(body, 4)
    encoding, pos = _string(body, pos)
    (n,) = _U32.unpack_from(body, pos)
    return _Channel(cid, schema_id, topic, encoding, bytes(body[pos + 4 : pos + 4 + n]))


def _decompress_prefix(data: bytes, compression: str, whole: bool) -> bytes:
    """A chunk's records: all of them for a whole chunk, else the longest prefix the stream decodes to."""
    if compression in ("", "none"):
        return data
    if compression == "zstd":
        try:
            from compression import zstd  # Python >= 3.14
        except ImportError:
            from backports import zstd
        return zstd.decompress(data) if whole else zstd.ZstdDecompressor().decompress(data)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data) if whole else lz4.frame.LZ4FrameDecompressor().decompress(data)
    msg = f"unsupported chunk compression {compression!r}"
    raise ValueError(msg)


def _inner_records(buf: memoryview) -> Iterator[tuple[int, memoryview, bool]]:
    """(opcode, body, complete) of the records in a chunk's record area, last one possibly incomplete."""
    pos = 0
    while pos + _REC_HEAD.size <= len(buf):
        op, length = _REC_HEAD.unpack_from(buf, pos)
        end = pos + _REC_HEAD.size + length
        if end > len(buf):
            yield op, buf[pos + _REC_HEAD.size :], False
            return
        yield op, buf[pos + _REC_HEAD.size : end], True
        pos = end
    if pos < len(buf):
        yield 0, buf[pos:], False


class _Scanner:
    """One sequential pass over a file's data section (see module docstring)."""

    def __init__(self, path: Path, stop_at: int | None = None) -> None:
        self.rec = Recovery(path, path.stat().st_size)
        self.stop_at = self.rec.size if stop_at is None else stop_at

    def _header(self, bio: BinaryIO) -> None:
        head = bio.read(len(MAGIC) + _REC_HEAD.size)
        if head[: len(MAGIC)] != MAGIC or len(head) < len(MAGIC) + _REC_HEAD.size:
            raise BagError(f"{str(self.rec.path)!r} is not an mcap file (no mcap magic)")
        op, length = _REC_HEAD.unpack_from(head, len(MAGIC))
        body = memoryview(bio.read(min(length, 1 << 20)))
        if op != _OP_HEADER or len(body) != length:
            raise BagError(f"{str(self.rec.path)!r} is not an mcap file (no header record)")
        try:
            profile, _ = _string(body, 0)
        except (struct.error, UnicodeDecodeError) as err:
            raise BagError(f"{str(self.rec.path)!r} has a corrupt mcap header: {err}") from err
        if profile != "ros2":
            raise BagError(f"{str(self.rec.path)!r} is an mcap file of profile {profile!r}, not a ROS 2 bag")
        self.rec.end = bio.tell()

    def _message(self, body: memoryview, sink: list | None) -> None:
        cid, _, log_time, _ = _MSG_HEAD.unpack_from(body, 0)
        if cid not in self.rec.channels:
            return
        rec = self.rec
        rec.counts[cid] = rec.counts.get(cid, 0) + 1
        rec.first_ns = log_time if rec.first_ns is None else min(rec.first_ns, log_time)
        rec.last_ns = log_time if rec.last_ns is None else max(rec.last_ns, log_time)
        if sink is not None:
            sink.append((log_time, cid, body[_MSG_HEAD.size :]))

    def _record(self, op: int, body: memoryview, sink: list | None) -> None:
        if op == _OP_SCHEMA:
            schema = _schema(body)
            self.rec.schemas[schema.id] = schema
        elif op == _OP_CHANNEL:
            channel = _channel(body)
            self.rec.channels[channel.id] = channel
        elif op == _OP_MESSAGE:
            if len(body) < _MSG_HEAD.size:
                raise struct.error(f"message record of {len(body)} bytes")
            self._message(body, sink)

    def _chunk(self, body: memoryview, whole: bool, sink: list | None) -> bool:
        """Use the records of a (possibly partial) chunk body; True if every record of it was complete."""
        try:
            _, _, size, crc = _CHUNK_HEAD.unpack_from(body, 0)
            compression, pos = _string(body, _CHUNK_HEAD.size)
            (compressed,) = _U64.unpack_from(body, pos)
            data = bytes(body[pos + 8 : pos + 8 + compressed])
            whole = whole and len(data) == compressed
            records = memoryview(_decompress_prefix(data, compression, whole))
        except (struct.error, UnicodeDecodeError, ValueError, EOFError, RuntimeError):
            if whole:
                raise
            return False  # cut inside the chunk's header or its compressed stream: nothing more to read
        if whole and len(records) != size:
            raise ValueError(f"chunk decompressed to {len(records)} bytes, not {size}")
        if whole and crc:
            import zlib

            if zlib.crc32(records) != crc:
                raise ValueError("chunk checksum mismatch")
        chunk: list = [] if sink is not None else None
        all_complete = True
        for op, inner, complete in _inner_records(records):
            if not complete:
                all_complete = False
                break
            self._record(op, inner, chunk)
        if chunk:
            chunk.sort(key=lambda m: m[0])  # a chunk is yielded in log-time order, as rosbags does
            sink.extend(chunk)
        return all_complete and len(records) == size

    def run(self, sink_factory=None) -> Iterator[list]:
        """Walk the data section; yields batches of (log_time, channel id, data) when ``sink_factory`` is set."""
        rec = self.rec
        with rec.path.open("rb") as bio:
            self._header(bio)
            while rec.end < self.stop_at:
                head = bio.read(_REC_HEAD.size)
                if len(head) < _REC_HEAD.size:
                    rec.reason = "the file ends inside a record header"
                    return
                op, length = _REC_HEAD.unpack_from(head)
                body_start = rec.end + _REC_HEAD.size
                whole = body_start + length <= self.stop_at
                if op in (_OP_DATA_END, _OP_FOOTER):
                    rec.complete, rec.end = True, min(body_start + length, self.stop_at)
                    bio.seek(rec.size - len(MAGIC))
                    rec.intact = rec.size >= 2 * len(MAGIC) and bio.read(len(MAGIC)) == MAGIC
                    rec.reason = "the summary or footer is cut off"
                    return
                if not whole and op != _OP_CHUNK:
                    rec.reason = f"the file ends inside a record (opcode {op:#04x}) at byte {rec.end}"
                    return
                body = memoryview(bio.read(min(length, self.stop_at - body_start)))
                sink = sink_factory() if sink_factory is not None else None
                try:
                    if op == _OP_CHUNK:
                        whole = self._chunk(body, whole, sink) and whole
                    else:
                        self._record(op, body, sink)
                except (struct.error, ValueError, UnicodeDecodeError, OSError) as err:
                    rec.reason = f"a corrupt record (opcode {op:#04x}) at byte {rec.end}: {err}"
                    return
                if sink:
                    yield sink
                if not whole:
                    rec.reason = f"the file ends inside the chunk that starts at byte {rec.end}"
                    return
                rec.end = body_start + length
            rec.reason = "the file ends without a summary or footer"


def scan_mcap(path: str | Path) -> Recovery:
    """Metadata of everything readable in ``path`` (channels, counts, time span, where the readable part ends).

    Raises:
        BagError: the file is not a ROS 2 mcap file.
    """
    scanner = _Scanner(Path(path))
    for _ in scanner.run():
        pass
    return scanner.rec


def _types_from_schema(schema: _Schema) -> dict:
    """Message types of one embedded definition (ros2msg, or ros2idl possibly concatenated), as rosbags does."""
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    if not schema.data:
        return {}
    if schema.encoding == "ros2msg":
        return get_types_from_msg(schema.data, schema.name)
    sep = "=" * 80 + "\n"
    parts = [p.split("\n", 1)[1] for p in schema.data.split(sep)[1:]] if schema.data.startswith(sep) else [schema.data]
    types: dict = {}
    for idl in parts:
        types.update(get_types_from_idl(idl))
    return types


class RecoveredMcapReader:
    """``AnyReader``-like reader over the readable part of one or more (split) mcap files of one recording."""

    is2 = True

    def __init__(self, paths: Sequence[Path], *, default_typestore=None) -> None:
        self.paths = [Path(p) for p in paths]
        self.default_typestore = default_typestore
        self.recoveries: list[Recovery] = []
        self.connections: list = []
        self.typestore = None
        self._by_key: dict[tuple[int, int], object] = {}

    def open(self) -> None:
        from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinition, MessageDefinitionFormat
        from rosbags.rosbag2.storage_mcap import get_qos
        from rosbags.typesys import Stores, get_typestore

        formats = {"ros2msg": MessageDefinitionFormat.MSG, "ros2idl": MessageDefinitionFormat.IDL}
        types = dict(self.default_typestore.fielddefs) if self.default_typestore is not None else {}
        self.recoveries = [scan_mcap(p) for p in self.paths]
        for index, rec in enumerate(self.recoveries):
            for cid, channel in sorted(rec.channels.items()):
                schema = rec.schemas.get(channel.schema_id)
                msgdef = MessageDefinition(MessageDefinitionFormat.NONE, "")
                if schema is not None:
                    types.update(_types_from_schema(schema))
                    msgdef = MessageDefinition(formats.get(schema.encoding, msgdef.format), schema.data)
                conn = Connection(
                    index << 16 | cid,
                    channel.topic,
                    schema.name if schema is not None else "",
                    msgdef,
                    "",
                    rec.counts.get(cid, 0),
                    ConnectionExtRosbag2(channel.encoding, get_qos(channel.metadata)),
                    self,
                )
                self.connections.append(conn)
                self._by_key[(index, cid)] = conn
        store = get_typestore(Stores.EMPTY)
        store.register(types)
        self.typestore = store

    def close(self) -> None:
        self.connections = []
        self._by_key = {}

    @property
    def message_count(self) -> int:
        return sum(r.messages for r in self.recoveries)

    @property
    def start_time(self) -> int:
        firsts = [r.first_ns for r in self.recoveries if r.first_ns is not None]
        return min(firsts) if firsts else 0

    @property
    def end_time(self) -> int:
        """One past the latest message, as ``AnyReader.end_time``."""
        lasts = [r.last_ns for r in self.recoveries if r.last_ns is not None]
        return max(lasts) + 1 if lasts else 0

    @property
    def duration(self) -> int:
        return self.end_time - self.start_time

    def deserialize(self, rawdata: bytes, typ: str) -> object:
        return self.typestore.deserialize_cdr(rawdata, typ)

    def messages(self, connections: Sequence = (), start: int | None = None, stop: int | None = None):
        """(connection, log time ns, raw CDR) in file order (log-time order within a chunk); empty = all."""
        wanted = {id(c) for c in connections}
        for index, rec in enumerate(self.recoveries):
            scanner = _Scanner(rec.path, stop_at=rec.size)  # the size scanned at open, should the file grow
            for batch in scanner.run(sink_factory=list):
                for log_time, cid, data in batch:
                    conn = self._by_key.get((index, cid))
                    if conn is None or (wanted and id(conn) not in wanted):
                        continue
                    if (start is None or log_time >= start) and (stop is None or log_time < stop):
                        yield conn, log_time, bytes(data)


def _mcap_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path] if path.suffix != ".bag" else []
    return sorted(path.glob("*.mcap")) if path.is_dir() else []


def _starts_like_mcap(path: Path) -> bool:
    try:
        with path.open("rb") as bio:
            return bio.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def open_reader(path: str | Path, *, default_typestore=None):
    """An open rosbags ``AnyReader`` for ``path``, or a :class:`RecoveredMcapReader` for a truncated mcap.

    Raises:
        BagError: neither can read it (the message is rosbags' error, naming the file).
    """
    from rosbags.highlevel import AnyReader

    path = Path(path)
    try:
        reader = AnyReader([path], default_typestore=default_typestore)
        reader.open()
        return reader
    except Exception as err:  # rosbags raises many types for corrupt files
        error = BagError(f"cannot open bag {str(path)!r}: {type(err).__name__}: {err}")
        files = _mcap_files(path)
        if not files or not all(_starts_like_mcap(f) for f in files):
            raise error from err
        reader = RecoveredMcapReader(files, default_typestore=default_typestore)
        try:
            reader.open()
        except BagError:
            raise error from err
        damaged = [r for r in reader.recoveries if not r.intact]
        if not damaged or not reader.connections:
            raise error from err  # an intact file rosbags refuses, or nothing readable: not a truncation
    for rec in damaged:
        stat = rec.path.stat()
        key = (str(rec.path.resolve()), stat.st_size, stat.st_mtime_ns)
        if key not in _warned:
            _warned.add(key)
            log.warning("%s", rec.describe())
    return reader

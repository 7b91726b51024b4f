"""Read MVSEC-layout bags: raw event messages and ground-truth depth images, in bag order.

Works on ROS 2 bags (``rosbags-convert`` output: mcap or sqlite3, a directory or a
single ``.mcap`` file) and on unconverted ROS 1 ``.bag`` files, through
``rosbags.highlevel.AnyReader``; an mcap cut off by a killed recorder is read up to
its last complete message (:mod:`~e2depth_ros.evaluation.bag_recovery`, one warning).
Event messages are handed out as raw bytes for our
own decoders (never deserialised per event by rosbags); only the depth images are
deserialised here.  Every failure of the bag library becomes a one-line
:class:`~e2depth_ros.errors.BagError` naming the file.
"""

from __future__ import annotations

import heapq
import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np

from e2depth_ros.camera import focal_from_camera_matrix, principal_row_from_camera_matrix
from e2depth_ros.camera_mounting import TF_STATIC_TOPIC
from e2depth_ros.errors import BagError, ConfigError

__all__ = [
    "DEFAULT_CAMERA_INFO_TOPIC",
    "DEFAULT_DEPTH_TOPIC",
    "DEFAULT_EVENTS_TOPIC",
    "DepthImage",
    "EventMessage",
    "GroundTruthBag",
    "ground_truth_sibling",
    "image_to_depth_m",
]

log = logging.getLogger(__name__)

T = TypeVar("T")

DEFAULT_EVENTS_TOPIC = "/davis/left/events"
DEFAULT_DEPTH_TOPIC = "/davis/left/depth_image_raw"
DEFAULT_CAMERA_INFO_TOPIC = "/davis/left/camera_info"

#: bag message type -> decoder type name (``msg_adapters``), per bag generation
_EVENT_TYPES_ROS2 = {
    "dvs_msgs/msg/EventArray": "dvs_msgs/msg/EventArray",
    "event_camera_msgs/msg/EventPacket": "event_camera_msgs/msg/EventPacket",
}
_EVENT_TYPES_ROS1 = {"dvs_msgs/msg/EventArray": "dvs_msgs/EventArray"}
_IMAGE_TYPE = "sensor_msgs/msg/Image"
_CAMERA_INFO_TYPES = ("sensor_msgs/msg/CameraInfo", "sensor_msgs/CameraInfo")
_TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf2_msgs/TFMessage")


@dataclass(frozen=True, slots=True)
class EventMessage:
    """One raw event message; ``bag_time_ns`` is the recording time, not event time."""

    raw: bytes
    bag_time_ns: int


@dataclass(frozen=True, slots=True)
class DepthImage:
    """One ground-truth frame: header stamp (sensor time, ns) and (H, W) float32 metres, NaN invalid."""

    stamp_ns: int
    depth_m: np.ndarray


def image_to_depth_m(
    encoding: str, height: int, width: int, step: int, big_endian: bool, data: np.ndarray
) -> np.ndarray:
    """``sensor_msgs/Image`` payload -> (H, W) float32 metres, NaN = invalid.

    ``32FC1`` is metres (non-finite and <= 0 become NaN); ``16UC1`` is millimetres
    with 0 = invalid (REP 118).
    """
    kinds = {"32FC1": (">f4" if big_endian else "<f4", 4), "16UC1": (">u2" if big_endian else "<u2", 2)}
    if encoding not in kinds:
        msg = f"depth image encoding {encoding!r} is not supported (expected 32FC1 or 16UC1)"
        raise BagError(msg)
    dtype, size = kinds[encoding]
    buf = np.asarray(data, dtype=np.uint8).reshape(-1)
    if step < width * size or buf.size < step * height:
        msg = f"depth image {width}x{height} {encoding} step {step} does not fit {buf.size} data bytes"
        raise BagError(msg)
    rows = buf[: step * height].reshape(height, step)[:, : width * size]
    values = np.ascontiguousarray(rows).view(dtype).reshape(height, width).astype(np.float32)
    if encoding == "16UC1":
        values = np.where(values == 0, np.nan, values / 1000.0).astype(np.float32)
    values[~np.isfinite(values) | (values <= 0)] = np.nan
    return values


def _is_events(connection) -> bool:
    return connection.msgtype in _EVENT_TYPES_ROS2  # rosbags names ROS 1 types the same way


def _is_depth(connection) -> bool:
    return connection.msgtype == _IMAGE_TYPE and "depth" in connection.topic


def _fallback_topic(reader, topic: str, default: str, fits: Callable[[object], bool]) -> str:
    """``topic``, or where the default name is absent the one topic that ``fits`` (logged): a bag
    recorded with another driver's names (``/dvs/events``, ``/cam0/events``, MVSEC's ``depth_image_rect``)."""
    if topic != default or any(c.topic == topic for c in reader.connections):
        return topic
    candidates = sorted({c.topic for c in reader.connections if fits(c)})
    if len(candidates) != 1:
        return topic  # none or several: the caller's error lists the topics
    log.warning("the bag has no %s: using %s, its only topic of that kind", topic, candidates[0])
    return candidates[0]


def ground_truth_sibling(path: Path) -> Path | None:
    """MVSEC's ground-truth bag beside a data bag: ``X_data.bag`` -> ``X_gt.bag`` (any suffix, or a
    converted rosbag2 directory ``X_data/`` -> ``X_gt/``), if it exists; None otherwise."""
    stem = path.name[: -len(path.suffix)] if path.suffix and path.is_file() else path.name
    if not stem.endswith("_data"):
        return None
    sibling = path.with_name(stem[: -len("_data")] + "_gt" + (path.name[len(stem) :]))
    return sibling if sibling.exists() else None


class GroundTruthBag:
    """An open bag with an events topic and a depth topic.

    Use as a context manager; :meth:`stream` yields :class:`EventMessage` and
    :class:`DepthImage` items in bag (recording) order, :meth:`depth_stamps` reads
    only the depth topic.  ``gt_path``: a second bag that holds the depth topic, as MVSEC
    records it (``*_data`` with the events and the camera_info, ``*_gt`` with the depth); the
    two are merged in recording order.  Without ``gt_path``, a bag named ``*_data`` that lacks the
    depth topic takes it from the ``*_gt`` bag beside it (:func:`ground_truth_sibling`, logged).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        events_topic: str = DEFAULT_EVENTS_TOPIC,
        depth_topic: str | None = DEFAULT_DEPTH_TOPIC,
        gt_path: str | Path | None = None,
    ) -> None:
        self.path = Path(path)
        self.gt_path = Path(gt_path) if gt_path is not None else None
        self.events_topic = events_topic
        self.depth_topic = depth_topic
        self._readers: list = []
        self._open = False
        self._reader = self._open_reader(self.path)
        events_topic = self.events_topic = _fallback_topic(self._reader, events_topic, DEFAULT_EVENTS_TOPIC, _is_events)
        if self.gt_path is None and depth_topic and all(c.topic != depth_topic for c in self._reader.connections):
            self.gt_path = ground_truth_sibling(self.path)
            if self.gt_path is not None:
                log.info("%s has no %s: reading the depth from %s beside it", self.path, depth_topic, self.gt_path)
        self._gt_reader = self._open_reader(self.gt_path) if self.gt_path is not None else self._reader
        if depth_topic:
            depth_topic = self.depth_topic = _fallback_topic(
                self._gt_reader, depth_topic, DEFAULT_DEPTH_TOPIC, _is_depth
            )
        self._events = self._connections(self._reader, self.path, events_topic)
        msgtype = self._events[0].msgtype
        table = _EVENT_TYPES_ROS2 if self._reader.is2 else _EVENT_TYPES_ROS1
        if msgtype not in table:
            self.close()
            msg = f"events topic {events_topic!r} in {str(self.path)!r} has unsupported type {msgtype!r}"
            raise BagError(msg)
        self.events_type = table[msgtype]
        depth_bag = self.gt_path or self.path
        self._depth = self._connections(self._gt_reader, depth_bag, depth_topic) if depth_topic else []
        if self._depth and self._depth[0].msgtype != _IMAGE_TYPE:
            self.close()
            got = self._depth[0].msgtype
            msg = f"depth topic {depth_topic!r} in {str(depth_bag)!r} has type {got!r}, not {_IMAGE_TYPE}"
            raise BagError(msg)

    def _open_reader(self, path: Path):
        from rosbags.typesys import Stores, get_typestore

        from e2depth_ros.evaluation.bag_recovery import open_reader

        if not path.exists():
            self.close()
            msg = f"bag {str(path)!r} does not exist"
            raise BagError(msg)
        try:
            reader = open_reader(path, default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        except BagError:
            self.close()
            raise
        self._readers.append(reader)
        self._open = True
        return reader

    def _connections(self, reader, path: Path, topic: str) -> list:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            topics = sorted({c.topic for c in reader.connections})
            self.close()
            hint = ""
            if reader is self._reader and topic == self.depth_topic and self.gt_path is None:
                hint = " (MVSEC records depth in a separate *_gt bag: e2depth replay DATA_BAG --gt-bag GT_BAG)"
            msg = f"bag {str(path)!r} has no topic {topic!r}; topics: {topics}{hint}"
            raise BagError(msg)
        return conns

    def __enter__(self) -> GroundTruthBag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._open:
            self._open = False
            for reader in self._readers:
                reader.close()

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages per topic as recorded in the bag index."""
        return {c.topic: c.msgcount for c in self._events + self._depth}

    def _depth_image(self, raw: bytes) -> DepthImage:
        try:
            msg = self._gt_reader.deserialize(raw, _IMAGE_TYPE)
        except Exception as err:
            text = f"cannot deserialise a depth image in {str(self.gt_path or self.path)!r}: {err}"
            raise BagError(text) from err
        stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        depth = image_to_depth_m(msg.encoding, msg.height, msg.width, msg.step, bool(msg.is_bigendian), msg.data)
        return DepthImage(stamp, depth)

    def _messages(self, connections: list, reader=None) -> Iterator[tuple[object, int, bytes]]:
        if not connections:  # rosbags reads an empty connection list as "every message"
            return
        reader = reader or self._reader
        try:
            yield from reader.messages(connections=connections)
        except BagError:
            raise
        except Exception as err:
            path = self.gt_path if reader is not self._reader else self.path
            msg = f"bag {str(path)!r} is corrupted or truncated: {type(err).__name__}: {err}"
            raise BagError(msg) from err

    def stream(self) -> Iterator[EventMessage | DepthImage]:
        """Event messages (raw) and depth images, interleaved in recording order (across both bags)."""
        if self._gt_reader is self._reader:
            items = self._messages(self._events + self._depth)
        else:
            items = heapq.merge(
                self._messages(self._events), self._messages(self._depth, self._gt_reader), key=lambda m: m[1]
            )
        depth_ids = {id(c) for c in self._depth}
        for conn, bag_time, raw in items:
            if id(conn) in depth_ids:
                yield self._depth_image(raw)
            else:
                yield EventMessage(bytes(raw), int(bag_time))

    def depth_frames(self) -> Iterator[DepthImage]:
        """Only the depth images, in bag order."""
        for _, _, raw in self._messages(self._depth, self._gt_reader):
            yield self._depth_image(raw)

    def camera_calibration(self, topic: str = DEFAULT_CAMERA_INFO_TOPIC) -> tuple[np.ndarray, int] | None:
        """``K`` (9,) and image height of the first ``sensor_msgs/CameraInfo`` on ``topic``; None if no bag has one.

        MVSEC bags carry ``/davis/left/camera_info`` next to the events (the ground-truth bag is searched second).
        """

        def calibration(info) -> tuple[np.ndarray, int]:
            k = info.k if hasattr(info, "k") else info.K
            return np.asarray(k, dtype=np.float64).ravel(), int(info.height)

        return next(self._deserialised(topic, _CAMERA_INFO_TYPES, "camera_info", calibration, first=True), None)

    def _deserialised(
        self, topic: str, types: tuple[str, ...], what: str, read: Callable[[object], T], *, first: bool = False
    ) -> Iterator[T]:
        """``read`` of every message of ``types`` on ``topic``, the data bag's first (``first``: the first message
        of each bag's first such connection); a failure to deserialise or read one is a BagError naming ``what``."""
        for reader in dict.fromkeys((self._reader, self._gt_reader)):
            conns = [c for c in reader.connections if c.topic == topic and c.msgtype in types]
            for conn, _, raw in self._messages(conns[:1] if first else conns, reader):
                try:
                    value = read(reader.deserialize(raw, conn.msgtype))
                except Exception as err:
                    path = self.path if reader is self._reader else self.gt_path
                    msg = f"cannot deserialise a {what} in {str(path)!r}: {err}"
                    raise BagError(msg) from err
                yield value
                if first:
                    break

    def static_transforms(self, topic: str = TF_STATIC_TOPIC) -> list:
        """Every ``tf2_msgs/TFMessage`` on ``topic`` in either bag, deserialised, in bag order; [] without one.

        A robot's recording latches its fixed joints there, the camera's mounting among them.
        """
        return list(self._deserialised(topic, _TF_TYPES, f"TFMessage on {topic!r}", lambda msg: msg))

    def camera_focal_px(self, topic: str = DEFAULT_CAMERA_INFO_TOPIC) -> float | None:
        """Focal length (px) of the first camera_info on ``topic``; None without one or for an all-zero ``K``."""
        return self._from_calibration(topic, lambda k, _height: focal_from_camera_matrix(k))

    def camera_principal_row(self, topic: str = DEFAULT_CAMERA_INFO_TOPIC) -> tuple[float, int] | None:
        """``(cy, image height)`` of the first camera_info on ``topic`` (the ground scale's horizon); None without."""
        calibration = self._from_calibration(topic, lambda k, rows: (principal_row_from_camera_matrix(k, rows), rows))
        return calibration if calibration is not None and calibration[0] is not None else None

    def _from_calibration(self, topic: str, read: Callable[[np.ndarray, int], T]) -> T | None:
        calibration = self.camera_calibration(topic)
        if calibration is None:
            return None
        try:
            return read(*calibration)
        except ConfigError as err:
            msg = f"bag {str(self.path)!r}: unusable camera_info on {topic!r}: {err}"
            raise BagError(msg) from err

    def focal_source(self, topic: str = DEFAULT_CAMERA_INFO_TOPIC) -> str:
        """Where :meth:`camera_focal_px` reads the focal length, for log lines and JSON."""
        return f"bag {topic}"

    def depth_stamps(self) -> np.ndarray:
        """(F,) int64 header stamps of the depth images, sorted (a first pass over the depth topic)."""
        return np.sort(np.asarray([d.stamp_ns for d in self.depth_frames()], dtype=np.int64))

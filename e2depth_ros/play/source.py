"""A bag's messages as CDR bytes, per topic, inside a time window: what the player publishes.

Any bag ``open_reader`` reads (rosbag2 mcap or sqlite3, ROS 1, a truncated mcap).  ROS 2
bags hold CDR already and their bytes go out untouched; ROS 1 messages are converted:
event arrays by our vectorised decoder and encoder (a per-event generic conversion would
be slow), every other type deserialised and serialised again as CDR by the typestore of
the bag's own definitions.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from e2depth_ros.errors import BagError

__all__ = ["PlayMessage", "PlayTopic", "PlaybackSource"]

log = logging.getLogger(__name__)

_DVS_EVENT_ARRAY = "dvs_msgs/msg/EventArray"


@dataclass
class PlayTopic:
    """One topic of the bag: its type, its connections and the QoS offers recorded for it."""

    name: str
    msgtype: str
    connections: list = field(default_factory=list)
    offers: list = field(default_factory=list)

    @property
    def count(self) -> int:
        return sum(c.msgcount for c in self.connections)


@dataclass(frozen=True, slots=True)
class PlayMessage:
    topic: str
    bag_ns: int
    raw: bytes


class PlaybackSource:
    """An open bag, restricted to ``topics`` (all when empty) and ``[start_s, start_s + duration_s)``.

    ``start_s`` counts from the bag's first message; ``duration_s`` None = to the end.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        topics: Sequence[str] = (),
        start_s: float = 0.0,
        duration_s: float | None = None,
    ) -> None:
        from rosbags.typesys import Stores, get_typestore

        from e2depth_ros.evaluation.bag_recovery import open_reader

        if start_s < 0 or (duration_s is not None and not duration_s > 0):
            msg = f"need start >= 0 and duration > 0 (s), got {start_s} and {duration_s}"
            raise BagError(msg)
        self.path = Path(path)
        if not self.path.exists():
            msg = f"bag {str(self.path)!r} does not exist"
            raise BagError(msg)
        self._reader = open_reader(self.path, default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        self.decode_errors = 0
        try:
            self.topics = self._select(topics)
        except BagError:
            self.close()
            raise
        first = self._reader.start_time
        self.start_ns = first + round(start_s * 1e9)
        self.stop_ns = None if duration_s is None else self.start_ns + round(duration_s * 1e9)

    def _select(self, wanted: Sequence[str]) -> dict[str, PlayTopic]:
        topics: dict[str, PlayTopic] = {}
        for conn in self._reader.connections:
            topic = topics.setdefault(conn.topic, PlayTopic(conn.topic, conn.msgtype))
            if conn.msgtype != topic.msgtype:
                log.warning("%s: connections of type %s left out (playing %s)", conn.topic, conn.msgtype, topic.msgtype)
                continue
            topic.connections.append(conn)
            topic.offers.extend(getattr(conn.ext, "offered_qos_profiles", None) or [])
        if wanted:
            missing = sorted(set(wanted) - set(topics))
            if missing:
                msg = f"bag {str(self.path)!r} has no topic {missing}; topics: {sorted(topics)}"
                raise BagError(msg)
            topics = {name: topics[name] for name in wanted}
        return topics

    def drop(self, topic: str) -> None:
        """Leave a topic out (its type cannot be published here)."""
        self.topics.pop(topic, None)

    def _cdr(self, conn, raw: bytes | memoryview) -> bytes:
        if self._reader.is2:
            return bytes(raw)
        if conn.msgtype == _DVS_EVENT_ARRAY:
            import msg_adapters

            batch = msg_adapters.decode(msg_adapters.DVS_EVENT_ARRAY_ROS1, raw)
            return msg_adapters.encode_event_array(batch, stamp_ns=batch.stamp_ns)
        # through the message object, as replay reads ROS 1 depth (rosbags' direct ros1_to_cdr expects a
        # Header seq that its own ROS 1 deserialiser does not)
        message = self._reader.deserialize(raw, conn.msgtype)
        return bytes(self._reader.typestore.serialize_cdr(message, conn.msgtype))

    def messages(self) -> Iterator[PlayMessage]:
        """The selected messages in bag order, as CDR; a fresh pass on every call (loops)."""
        conns = [c for t in self.topics.values() for c in t.connections]
        if not conns:  # rosbags reads an empty connection list as "every message"
            return
        try:
            for conn, bag_ns, raw in self._reader.messages(connections=conns, start=self.start_ns, stop=self.stop_ns):
                try:
                    cdr = self._cdr(conn, raw)
                except Exception as err:  # one unconvertible ROS 1 record is counted and skipped
                    self.decode_errors += 1
                    log.warning("skipping a message on %s that cannot be converted: %s", conn.topic, err)
                    continue
                yield PlayMessage(conn.topic, int(bag_ns), cdr)
        except BagError:
            raise
        except Exception as err:
            msg = f"bag {str(self.path)!r} is corrupted or truncated: {type(err).__name__}: {err}"
            raise BagError(msg) from err

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self) -> PlaybackSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

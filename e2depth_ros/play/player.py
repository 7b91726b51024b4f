"""rclpy publishers for a :class:`~e2depth_ros.play.source.PlaybackSource`, paced by a schedule.

One thread, no executor: publishers need no spinning.  Each message is published as the
bag's CDR bytes (``Publisher.publish(bytes)``) on a publisher of its type, so nothing is
deserialised; ``/clock`` (``rosgraph_msgs/Clock``, for ``use_sim_time``) ticks at a fixed
wall rate between messages with the bag time that is due, never ahead of the data.
"""

from __future__ import annotations

import importlib
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from e2depth_ros.errors import ConfigError
from e2depth_ros.play.qos import playback_qos
from e2depth_ros.play.schedule import PlaybackSchedule, ScheduleReport
from e2depth_ros.play.source import PlaybackSource

__all__ = ["CLOCK_TOPIC", "PlayOptions", "Player", "message_class"]

log = logging.getLogger(__name__)

CLOCK_TOPIC = "/clock"


def message_class(msgtype: str) -> type | None:
    """The rclpy message class of ``pkg/msg/Name``; None when its Python package is not installed."""
    parts = msgtype.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        return None
    try:
        return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2], None)
    except ImportError:
        return None


@dataclass(frozen=True)
class PlayOptions:
    """``rate`` > 0; ``clock_hz`` 0 = no /clock; ``wait_for``: topics that need a subscriber before the start.

    ``wait_settle_s``: how long to wait after they have one, for the subscriber's side of the
    match (see :meth:`Player.wait_for_subscribers`).
    """

    rate: float = 1.0
    loop: bool = False
    clock_hz: float = 0.0
    reliability: str = "auto"
    wait_for: Sequence[str] = ()
    wait_timeout_s: float = 30.0
    wait_settle_s: float = 0.5
    delay_s: float = 0.0

    def __post_init__(self) -> None:
        if (
            not self.rate > 0
            or self.clock_hz < 0
            or self.delay_s < 0
            or not self.wait_timeout_s > 0
            or self.wait_settle_s < 0
        ):
            msg = (
                f"need rate > 0, clock rate >= 0, delay >= 0, wait timeout > 0 and wait settle >= 0, got "
                f"{self.rate}, {self.clock_hz}, {self.delay_s}, {self.wait_timeout_s} and {self.wait_settle_s}"
            )
            raise ConfigError(msg)


class Player:
    """Publishers for every playable topic of ``source`` on ``node``; :meth:`run` plays (and loops)."""

    def __init__(self, node: Node, source: PlaybackSource, options: PlayOptions) -> None:
        self.node, self.source, self.options = node, source, options
        self.publishers = {}
        self.qos_notes: dict[str, str] = {}
        self.skipped: dict[str, str] = {}
        for name, topic in list(source.topics.items()):
            cls = message_class(topic.msgtype)
            if cls is None:
                self.skipped[name] = topic.msgtype
                source.drop(name)
                continue
            profile, note = playback_qos(topic.msgtype, topic.offers, options.reliability, name)
            self.publishers[name] = node.create_publisher(cls, name, profile)
            self.qos_notes[name] = note
        if self.skipped:
            log.warning("not played (no Python message package for their type here): %s", self.skipped)
        if not self.publishers:
            msg = f"nothing to play in {str(source.path)!r}: no topic of a type rclpy can publish here"
            raise ConfigError(msg)
        self._clock_pub = self._clock_msg = None
        if options.clock_hz:
            from rosgraph_msgs.msg import Clock

            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=1,
                reliability=ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.VOLATILE,
            )
            self._clock_pub, self._clock_msg = node.create_publisher(Clock, CLOCK_TOPIC, qos), Clock()
        missing = [t for t in options.wait_for if t not in self.publishers and t != CLOCK_TOPIC]
        if missing:
            msg = f"--wait-for names topics that are not played: {missing}; played: {sorted(self.publishers)}"
            raise ConfigError(msg)

    def wait_for_subscribers(self) -> None:
        """Block until every ``wait_for`` topic has a subscriber (ConfigError after the timeout), then settle.

        DDS discovery is asymmetric: ``get_subscription_count`` counts our writer's match,
        and the subscriber matches our writer in turn a little later.  Until then it drops
        what we send: for good when best effort, while a reliable one gets it repaired.
        Nothing here can see that side, hence ``wait_settle_s``.
        """
        pubs = {t: self._clock_pub if t == CLOCK_TOPIC else self.publishers[t] for t in self.options.wait_for}
        deadline = time.monotonic() + self.options.wait_timeout_s
        while any(p.get_subscription_count() == 0 for p in pubs.values()):
            if time.monotonic() > deadline:
                lonely = sorted(t for t, p in pubs.items() if p.get_subscription_count() == 0)
                msg = f"no subscriber on {lonely} within {self.options.wait_timeout_s:g} s"
                raise ConfigError(msg)
            time.sleep(0.02)
        time.sleep(self.options.wait_settle_s)

    def _publish_clock(self, bag_ns: int) -> None:
        sec, nanosec = divmod(int(bag_ns), 1_000_000_000)
        self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = sec, nanosec
        self._clock_pub.publish(self._clock_msg)

    def _wait_until(self, schedule: PlaybackSchedule, bag_ns: int, ticks: list[float]) -> None:
        """Sleep until ``bag_ns`` is due, ticking /clock (never past ``bag_ns``) on the way."""
        due = schedule.due(bag_ns)
        while True:
            now = time.monotonic()
            if self._clock_pub is not None and now >= ticks[0]:
                self._publish_clock(min(schedule.bag_now_ns(), bag_ns))
                ticks[0] = max(ticks[0] + 1.0 / self.options.clock_hz, now)
            if now >= due:
                return
            wake = min(due, ticks[0]) if self._clock_pub is not None else due
            time.sleep(max(0.0, wake - now))

    def run(self) -> ScheduleReport:
        """Play (every pass when looping) until the end or Ctrl-C; the lateness report."""
        schedule = PlaybackSchedule(self.options.rate)
        if self.options.wait_for:
            self.wait_for_subscribers()
        if self.options.delay_s:
            time.sleep(self.options.delay_s)
        try:
            while True:
                schedule.start(self.source.start_ns)
                ticks = [time.monotonic()]
                last = None
                for msg in self.source.messages():
                    self._wait_until(schedule, msg.bag_ns, ticks)
                    self.publishers[msg.topic].publish(msg.raw)
                    schedule.published(msg.bag_ns, msg.topic)
                    last = msg.bag_ns
                if self._clock_pub is not None and last is not None:
                    self._publish_clock(last)
                if not self.options.loop or last is None:
                    break
        except KeyboardInterrupt:
            log.info("interrupted")
        else:
            self.flush()
        return schedule.report

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until reliable subscribers acknowledged everything (the last messages die with the node otherwise)."""
        from rclpy.duration import Duration

        deadline = time.monotonic() + timeout_s
        acked = True
        for pub in self.publishers.values():
            left = max(0.0, deadline - time.monotonic())
            acked &= pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
        if not acked:
            log.warning("some reliable subscribers did not acknowledge the last messages within %g s", timeout_s)
        return acked

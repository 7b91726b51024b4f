"""Bag time -> wall time at a playback rate, and how far behind that schedule playback ran.

Messages are never dropped to catch up (as ``ros2 bag play``): a message that is due is
published at once, and its lateness is recorded, so a slow machine shows up in the report
instead of as missing data.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from e2depth_ros.errors import ConfigError

__all__ = ["LATE_S", "PlaybackSchedule", "ScheduleReport"]

#: a message published this much after its due time counts as late in the report
LATE_S = 0.010


@dataclass
class ScheduleReport:
    """Lateness of every published message against the requested rate."""

    rate: float
    messages: int = 0
    late: int = 0
    max_late_s: float = 0.0
    total_late_s: float = 0.0
    bag_s: float = 0.0
    wall_s: float = 0.0
    loops: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)

    @property
    def mean_late_s(self) -> float:
        return self.total_late_s / self.messages if self.messages else 0.0

    @property
    def effective_rate(self) -> float:
        """Bag seconds played per wall second (the requested rate when it kept up)."""
        return self.bag_s / self.wall_s if self.wall_s > 0 else 0.0

    def summary(self) -> str:
        behind = (1.0 - self.effective_rate / self.rate) * 100.0 if self.wall_s > 0 else 0.0
        return (
            f"played {self.messages} messages ({self.bag_s:.3f} s of bag"
            f"{f', {self.loops} loops' if self.loops else ''}) in {self.wall_s:.3f} s: "
            f"effective rate {self.effective_rate:.3f} (requested {self.rate:g}, {max(behind, 0.0):.1f} % behind); "
            f"{self.late} messages more than {LATE_S * 1e3:g} ms late, max {self.max_late_s * 1e3:.1f} ms, "
            f"mean {self.mean_late_s * 1e3:.2f} ms"
        )

    def as_dict(self) -> dict:
        return {
            "rate": self.rate,
            "messages": self.messages,
            "late": self.late,
            "max_late_s": self.max_late_s,
            "mean_late_s": self.mean_late_s,
            "bag_s": self.bag_s,
            "wall_s": self.wall_s,
            "effective_rate": self.effective_rate,
            "loops": self.loops,
            "per_topic": dict(self.per_topic),
        }


class PlaybackSchedule:
    """Maps bag time (ns) to ``time.monotonic()`` seconds: ``wall0 + (t - bag0) / rate``; restartable for loops."""

    def __init__(self, rate: float, clock=time.monotonic) -> None:
        if not rate > 0:
            msg = f"rate must be > 0, got {rate}"
            raise ConfigError(msg)
        self.rate = float(rate)
        self.clock = clock
        self.report = ScheduleReport(self.rate)
        self._bag0 = 0
        self._wall0 = 0.0
        self._played_bag_ns = 0
        self._first_wall: float | None = None

    def start(self, bag0_ns: int) -> None:
        """Begin (or, for a loop, begin again) with ``bag0_ns`` due now."""
        if self._first_wall is not None:
            self.report.loops += 1
        self._bag0, self._wall0 = int(bag0_ns), self.clock()
        self._first_wall = self._first_wall if self._first_wall is not None else self._wall0
        self._played_bag_ns = 0

    def due(self, bag_ns: int) -> float:
        """Wall time (monotonic s) at which ``bag_ns`` is due."""
        return self._wall0 + (int(bag_ns) - self._bag0) / 1e9 / self.rate

    def bag_now_ns(self) -> int:
        """The bag time that is due now (what ``/clock`` shows)."""
        return self._bag0 + round((self.clock() - self._wall0) * self.rate * 1e9)

    def published(self, bag_ns: int, topic: str) -> None:
        """Account one message published now."""
        late = max(0.0, self.clock() - self.due(bag_ns))
        rep = self.report
        rep.messages += 1
        rep.per_topic[topic] = rep.per_topic.get(topic, 0) + 1
        rep.total_late_s += late
        rep.max_late_s = max(rep.max_late_s, late)
        rep.late += late > LATE_S
        span = int(bag_ns) - self._bag0
        if span > self._played_bag_ns:
            rep.bag_s += (span - self._played_bag_ns) / 1e9
            self._played_bag_ns = span
        rep.wall_s = self.clock() - self._first_wall

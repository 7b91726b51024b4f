"""Hold the depth and the recurrent state through windows in which the camera stands still.

When the camera stops, a static scene sends only sensor noise (hot pixels, shot noise)
and the events of whatever moves in it.  The network, stepped on such windows, forgets
the scene it saw while moving: on the simulator's val346 sequences its error grows from
0.26 abs_rel in a stop's first frames to 0.59 after two seconds.  Its last depth from
motion stays right for everything that does not move, so this stage skips the network on
*quiet* windows and republishes that depth, keeping the state for when motion resumes.

A window is quiet when two things hold of its *structured* events (those with an event at
one of their eight neighbour pixels in the same window: noise events are mostly isolated,
the edges of a moving scene are not):

* their rate (per pixel and second) is below ``ratio`` times the median of the last
  ``history`` stepped windows', the recent level of motion.  Relative, so no sensor- or
  scene-specific threshold; a car decelerating to a crawl keeps stepping (the level follows
  it down), only the drop into a stop holds;
* they are under ``max_fraction`` of the window's events: what is left is mostly noise.  A
  moving camera passing from a textured stretch into a plain one also drops its rate, but
  its events stay edges (structured share ~0.9 on the simulator against 0.15-0.5 in stops),
  so it steps, and its level becomes the new reference.

A sensor or simulator without noise breaks the second test: in its stops the only events are
those of what moves, edges all of them (share ~1).  So a window whose structured rate is below
``deep_ratio`` times the level (0.1: a tenth) is quiet whatever its share.  On the recipe's
val346 sequences no moving window fell that low with edges (one of 1522 with noise, none of 420
without), while about half of the noise-free stop windows that the second test steps did.

A hold ends at the first window that is not quiet, or after ``max_hold_s`` of event time,
after which the network steps on a fresh reference.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from e2depth_ros.errors import ConfigError
from e2depth_ros.events.pixel_counts import pixel_event_counts
from e2depth_ros.types import Window

__all__ = ["Activity", "HoldConfig", "StandstillHold", "structured_activity", "window_activity"]


@dataclass(frozen=True)
class Activity:
    """``rate``: structured events per pixel and second; ``fraction``: their share of the window's events."""

    rate: float
    fraction: float


def structured_activity(counts: np.ndarray, duration_s: float) -> Activity:
    """Rate and share of the events with an event at one of their 8 neighbours; ``counts``: (H, W) events per pixel.

    Takes the counts so that the pipeline tallies a window's pixels once for this and its no-event mask.
    """
    height, width = counts.shape
    total = float(counts.sum())
    if duration_s <= 0 or total == 0:
        return Activity(0.0, 0.0)
    active = np.pad(counts > 0, 1).astype(np.uint8)
    neighbours = np.zeros((height, width), np.uint8)
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            if dy != 1 or dx != 1:
                neighbours += active[dy : dy + height, dx : dx + width]
    structured = float(counts[neighbours > 0].sum())
    return Activity(structured / (width * height) / duration_s, structured / total)


def window_activity(window: Window, width: int, height: int) -> Activity:
    """:func:`structured_activity` of a window's events on a ``width`` x ``height`` sensor (0, 0 if empty)."""
    if width <= 0 or height <= 0 or len(window.events) == 0:
        return Activity(0.0, 0.0)
    counts = pixel_event_counts(window.events.x, window.events.y, width, height)
    return structured_activity(counts, (window.t_end_ns - window.t_start_ns) / 1e9)


@dataclass(frozen=True)
class HoldConfig:
    """``ratio`` of the recent motion level and ``max_fraction`` of structured events; see the module docstring.

    The defaults were chosen on the 18 val346 sequences of the simulator recipe (ratio 0.15-0.5,
    max_fraction 0.6-1.0 tried; the card of the shipped model has the numbers), never on its tests;
    ``deep_ratio`` (0 = off; 0.1, 0.15, 0.2 tried) on those and on six of them rendered without noise.
    """

    ratio: float = 0.35
    max_fraction: float = 0.7
    deep_ratio: float = 0.1
    history: int = 40
    min_history: int = 5
    max_hold_s: float = 30.0

    def __post_init__(self) -> None:
        if not 0.0 < self.ratio < 1.0:
            msg = f"standstill hold ratio must be in (0, 1), got {self.ratio}"
            raise ConfigError(msg)
        if not 0.0 <= self.deep_ratio <= self.ratio:
            msg = f"standstill hold deep_ratio must be in [0, ratio = {self.ratio}], got {self.deep_ratio}"
            raise ConfigError(msg)
        if not 0.0 < self.max_fraction <= 1.0:
            msg = f"standstill hold max_fraction must be in (0, 1], got {self.max_fraction}"
            raise ConfigError(msg)
        if not 1 <= self.min_history <= self.history:
            msg = f"standstill hold needs 1 <= min_history <= history, got {self.min_history} and {self.history}"
            raise ConfigError(msg)
        if not self.max_hold_s > 0:
            msg = f"standstill hold max_hold_s must be > 0, got {self.max_hold_s}"
            raise ConfigError(msg)


class StandstillHold:
    """Decides, window by window, whether the pipeline holds its last depth instead of stepping.

    :meth:`quiet` is asked once per inferred window, in order, with its :class:`Activity`; :meth:`reset` with the
    recurrent state (a discontinuity makes the old level meaningless).
    """

    def __init__(self, config: HoldConfig | None = None) -> None:
        self.config = config or HoldConfig()
        self._levels: deque[float] = deque(maxlen=self.config.history)
        self._held_ns = 0

    def reset(self) -> None:
        self._levels.clear()
        self._held_ns = 0

    def quiet(self, activity: Activity, duration_ns: int) -> bool:
        """True: hold the window (``activity`` over ``duration_ns``).  False: step it; its level joins the reference."""
        cfg = self.config
        if len(self._levels) >= cfg.min_history:
            reference = float(np.median(self._levels))
            quiet = activity.rate < cfg.ratio * reference and (
                activity.fraction < cfg.max_fraction or activity.rate < cfg.deep_ratio * reference
            )
            if quiet and self._held_ns + duration_ns <= cfg.max_hold_s * 1e9:
                self._held_ns += duration_ns
                return True
            if quiet and self._held_ns:  # the hold ran out: measure afresh
                self._levels.clear()
        self._held_ns = 0
        self._levels.append(activity.rate)
        return False

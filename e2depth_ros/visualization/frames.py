"""Scored frames (prediction, ground truth, the window's events) to strips in sinks: replay and demo."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from e2depth_ros.evaluation.metrics import frame_metrics
from e2depth_ros.replay.matching import Match
from e2depth_ros.types import EventBatch
from e2depth_ros.visualization.strip import DepthColours, StripRenderer, events_image

__all__ = ["CORNER_METRICS", "ScoredFrameWriter"]

#: the per-frame metrics shown in the error panel's corner (NaN-safe "metric" flavour, all valid pixels)
CORNER_METRICS = ("abs_rel", "rmse", "delta1")


class ScoredFrameWriter:
    """A replay ``on_frame`` callback: render each scored pair and write it to every sink.

    The colour scale is ``[min_m, max_m]`` (the model's encoding range).
    """

    def __init__(self, sinks: Sequence, min_m: float, max_m: float) -> None:
        self.sinks = list(sinks)
        self.colours = DepthColours(min_m, max_m)
        self.max_m = max_m
        self.count = 0
        self._renderer: StripRenderer | None = None
        self._t0: int | None = None

    def render(self, match: Match, events: EventBatch | None, index: int) -> np.ndarray:
        """The strip of one scored pair (times in the title count from the first frame rendered)."""
        h, w = match.gt_m.shape
        if self._renderer is None:
            self._renderer = StripRenderer(self.colours, w, h)
            self._t0 = match.gt_stamp_ns
        if events is not None and len(events):
            ev = events_image(events.x, events.y, events.p, w, h)
        else:
            ev = np.zeros((h, w, 3), np.uint8)
        scores = frame_metrics(match.pred_m, match.gt_m, "metric", max_depth=self.max_m)["all"]
        title = f"frame {index}  t={(match.gt_stamp_ns - self._t0) / 1e9:.2f} s"
        return self._renderer.render(ev, match.pred_m, match.gt_m, {k: scores[k] for k in CORNER_METRICS}, title)

    def __call__(self, match: Match, events: EventBatch | None) -> None:
        strip = self.render(match, events, self.count)
        for sink in self.sinks:
            sink.write(strip)
        self.count += 1

    def close(self) -> None:
        for sink in self.sinks:
            sink.close()

"""One picture per frame: events | prediction | ground truth | error, a colour bar in metres, metrics.

Depth panels (prediction, ground truth, absolute error) share one logarithmic colour
scale from the encoding's D_min to D_max, the range the network can output, with the
colour bar ticked in metres; an error of 0 sits at the bottom of the scale, so colder
always means fewer metres.  Invalid pixels (NaN) are black.  Panels are scaled up by an
integer factor (nearest) so small sensors stay legible, and the strip is assembled with
numpy; matplotlib gives the colour map, Pillow the text.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Mapping

import numpy as np

from e2depth_ros.errors import ConfigError
from e2depth_ros.events.pixel_counts import pixel_event_counts

__all__ = ["DepthColours", "StripRenderer", "events_image", "require", "voxel_events_image"]

_INSTALL = "pip install 'e2depth_ros[video]' (matplotlib, pillow, av)"
_SEPARATOR_PX = 4
_BACKGROUND = (24, 24, 24)
_TEXT = (235, 235, 235)
_EVENT_COLOURS = np.array([[0, 0, 0], [40, 90, 255], [255, 60, 40]], np.uint8)  # none, negative, positive


def require(module: str, what: str):
    """Import an optional dependency, or stop with one line saying how to install it."""
    try:
        return importlib.import_module(module)
    except ImportError as err:
        msg = f"{what} needs the Python package {module.split('.')[0]!r}, which is not installed: {_INSTALL}"
        raise ConfigError(msg) from err


def events_image(x: np.ndarray, y: np.ndarray, p: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, 3) uint8: red where positive events dominate a pixel, blue for negative, black for none."""
    net = pixel_event_counts(x, y, width, height, weights=np.sign(np.asarray(p, np.float64)))
    hits = pixel_event_counts(x, y, width, height) > 0
    kind = np.where(net > 0, 2, np.where(hits, 1, 0))
    kind[(net == 0) & hits] = 2  # a tie still saw events: show them
    return _EVENT_COLOURS[kind]


def voxel_events_image(voxels: np.ndarray) -> np.ndarray:
    """(H, W, 3) events picture of a (B, H, W) voxel grid: the sign of its sum over time bins."""
    total = np.asarray(voxels, np.float64).sum(axis=0)
    kind = np.where(total > 0, 2, np.where(total < 0, 1, 0))
    return _EVENT_COLOURS[kind]


class DepthColours:
    """Metres -> RGB on a log scale ``[min_m, max_m]`` with a matplotlib colour map (256 steps)."""

    def __init__(self, min_m: float, max_m: float, cmap: str = "turbo") -> None:
        if not 0 < min_m < max_m:
            msg = f"need 0 < min_m < max_m for the colour scale, got {min_m} and {max_m}"
            raise ConfigError(msg)
        colormaps = require("matplotlib", "drawing depth").colormaps
        self.min_m, self.max_m = float(min_m), float(max_m)
        self.lut = np.round(colormaps[cmap](np.linspace(0.0, 1.0, 256))[:, :3] * 255).astype(np.uint8)

    def position(self, metres: np.ndarray) -> np.ndarray:
        """Where on the bar (0..1) each value lies; NaN stays NaN."""
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.clip(np.asarray(metres, np.float64), self.min_m, self.max_m)
            return np.log(d / self.min_m) / math.log(self.max_m / self.min_m)

    def __call__(self, metres: np.ndarray) -> np.ndarray:
        pos = self.position(metres)
        valid = np.isfinite(pos)
        rgb = self.lut[np.round(np.where(valid, pos, 0.0) * 255).astype(np.intp)]
        rgb[~valid] = 0
        return rgb

    def ticks(self) -> list[float]:
        """Round metre values inside the range, for the colour bar."""
        candidates = [0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000]
        inside = [v for v in candidates if self.min_m <= v <= self.max_m]
        return [self.min_m, *[v for v in inside if v / self.min_m > 1.15 and self.max_m / v > 1.15], self.max_m]


def _fmt_m(v: float) -> str:
    return f"{v:.1f}" if v < 10 else f"{v:.0f}"


class StripRenderer:
    """Renders strips for one sensor size; ``render`` takes whatever panels a frame has.

    ``scale`` 0 = the smallest integer that makes panels at least 200 px tall.
    """

    def __init__(self, colours: DepthColours, width: int, height: int, scale: int = 0) -> None:
        self.colours = colours
        self.width, self.height = int(width), int(height)
        self.scale = scale or max(1, math.ceil(200 / self.height))
        pil = require("PIL.Image", "drawing pictures")
        self._image = pil
        self._draw = require("PIL.ImageDraw", "drawing pictures")
        font = require("PIL.ImageFont", "drawing pictures")
        self.font_px = max(11, min(18, self.height * self.scale // 14))
        try:
            self._font = font.load_default(size=self.font_px)
        except TypeError:  # Pillow < 10.1 has only the fixed bitmap font
            self._font = font.load_default()
        self.header_px = self.font_px + 8

    def _up(self, rgb: np.ndarray) -> np.ndarray:
        s = self.scale
        return np.repeat(np.repeat(rgb, s, axis=0), s, axis=1) if s > 1 else rgb

    def _bar(self) -> tuple[np.ndarray, list[tuple[int, str]]]:
        """The colour bar (far at the top) and (row, label) of its ticks."""
        h = self.height * self.scale
        rows = 1.0 - (np.arange(h) + 0.5) / h
        pos = np.round(rows * 255).astype(np.intp)
        bar = np.repeat(self.colours.lut[pos][:, None, :], max(12, self.font_px), axis=1)
        ticks = [(round((1.0 - self.colours.position(np.array(v))) * (h - 1)), _fmt_m(v)) for v in self.colours.ticks()]
        return bar, ticks

    def render(
        self,
        events_rgb: np.ndarray,
        pred_m: np.ndarray,
        gt_m: np.ndarray | None = None,
        metrics: Mapping[str, float] | None = None,
        title: str = "",
    ) -> np.ndarray:
        """(H', W', 3) uint8 strip.  Without ``gt_m`` only events and prediction are drawn."""
        expected = (self.height, self.width)
        for name, arr in (("events", events_rgb[..., 0]), ("prediction", pred_m), ("ground truth", gt_m)):
            if arr is not None and arr.shape != expected:
                msg = f"{name} is {arr.shape[1]}x{arr.shape[0]} px, the strip is for {self.width}x{self.height}"
                raise ConfigError(msg)
        panels = [("events", events_rgb), ("prediction", self.colours(pred_m))]
        if gt_m is not None:
            error = np.abs(np.asarray(pred_m, np.float64) - gt_m)  # NaN where the ground truth is invalid
            panels += [("ground truth", self.colours(gt_m)), ("|error|", self.colours(error))]
        bar, ticks = self._bar()
        ph, pw = self.height * self.scale, self.width * self.scale
        label_w = 6 * self.font_px // 2 + 8
        width = len(panels) * (pw + _SEPARATOR_PX) + bar.shape[1] + label_w + _SEPARATOR_PX
        canvas = np.empty((self.header_px + ph + _SEPARATOR_PX, width, 3), np.uint8)
        canvas[:] = _BACKGROUND
        top = self.header_px
        for i, (_, rgb) in enumerate(panels):
            left = _SEPARATOR_PX + i * (pw + _SEPARATOR_PX)
            canvas[top : top + ph, left : left + pw] = self._up(rgb)
        bar_left = len(panels) * (pw + _SEPARATOR_PX) + _SEPARATOR_PX
        canvas[top : top + ph, bar_left : bar_left + bar.shape[1]] = bar
        image = self._image.fromarray(canvas)
        draw = self._draw.Draw(image)
        for i, (label, _) in enumerate(panels):
            draw.text((_SEPARATOR_PX + i * (pw + _SEPARATOR_PX) + 2, 3), label, fill=_TEXT, font=self._font)
        draw.text((bar_left + bar.shape[1] + 4, 3), "m", fill=_TEXT, font=self._font)
        for row, label in ticks:
            y = top + min(max(row - self.font_px // 2, 0), ph - self.font_px)
            draw.text((bar_left + bar.shape[1] + 4, y), label, fill=_TEXT, font=self._font)
        if title:
            right = draw.textlength(title, font=self._font)
            draw.text((bar_left - _SEPARATOR_PX - right - 2, 3), title, fill=_TEXT, font=self._font)
        if metrics:
            self._metrics_box(draw, metrics, _SEPARATOR_PX + (len(panels) - 1) * (pw + _SEPARATOR_PX), top)
        return np.asarray(image)

    def _metrics_box(self, draw, metrics: Mapping[str, float], left: int, top: int) -> None:
        lines = [f"{k} {v:.3f}" if abs(v) < 100 else f"{k} {v:.0f}" for k, v in metrics.items() if np.isfinite(v)]
        if not lines:
            lines = ["no valid pixels"]
        text = "\n".join(lines)
        box = draw.multiline_textbbox((left + 4, top + 4), text, font=self._font)
        draw.rectangle((box[0] - 3, box[1] - 3, box[2] + 3, box[3] + 3), fill=(0, 0, 0))
        draw.multiline_text((left + 4, top + 4), text, fill=_TEXT, font=self._font)

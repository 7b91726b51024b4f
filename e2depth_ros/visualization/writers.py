"""Where strips go: numbered PNG files and/or an mp4 video (H.264 through PyAV's bundled FFmpeg).

Video encoders need an even frame size, so frames are padded by one dark row/column when
needed; every frame of one video must have the size of the first.
"""

from __future__ import annotations

import logging
from fractions import Fraction
from pathlib import Path
from typing import Protocol

import numpy as np

from e2depth_ros.errors import ConfigError
from e2depth_ros.visualization.strip import require

__all__ = ["FrameSink", "Mp4Writer", "PngFrames", "open_sinks", "save_png"]

log = logging.getLogger(__name__)

#: tried in order; the first one this FFmpeg build has is used
_CODECS = ("libx264", "h264", "mpeg4")


class FrameSink(Protocol):
    def write(self, rgb: np.ndarray) -> Path | None: ...
    def close(self) -> None: ...


class PngFrames:
    """``DIR/frame_000000.png``, ``frame_000001.png``, ... (RGB, lossless)."""

    def __init__(self, directory: str | Path, prefix: str = "frame") -> None:
        self._image = require("PIL.Image", "--frames / --png")
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.prefix = prefix
        self.count = 0

    def write(self, rgb: np.ndarray) -> Path:
        path = self.directory / f"{self.prefix}_{self.count:06d}.png"
        self._image.fromarray(np.ascontiguousarray(rgb, np.uint8)).save(path, compress_level=3)
        self.count += 1
        return path

    def close(self) -> None:
        log.info("wrote %d PNG frames to %s", self.count, self.directory)


class Mp4Writer:
    """An mp4 at ``fps`` frames per second; ``close`` finishes the file."""

    def __init__(self, path: str | Path, fps: float = 20.0) -> None:
        self._av = require("av", "--video")
        if not fps > 0:
            msg = f"video fps must be > 0, got {fps}"
            raise ConfigError(msg)
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps = Fraction(fps).limit_denominator(1000)
        self._container = None
        self._stream = None
        self._size: tuple[int, int] | None = None
        self.count = 0

    def _open(self, height: int, width: int) -> None:
        codec = next((c for c in _CODECS if c in self._av.codecs_available), None)
        if codec is None:
            msg = f"this FFmpeg build (PyAV {self._av.__version__}) has none of the video encoders {_CODECS}"
            raise ConfigError(msg)
        self._container = self._av.open(str(self.path), mode="w")
        self._stream = self._container.add_stream(codec, rate=self.fps)
        self._stream.width, self._stream.height = width + width % 2, height + height % 2
        self._stream.pix_fmt = "yuv420p"
        if codec != "mpeg4":
            self._stream.options = {"crf": "18", "preset": "veryfast"}
        self._size = (height, width)

    def write(self, rgb: np.ndarray) -> None:
        rgb = np.ascontiguousarray(rgb, np.uint8)
        if self._size is None:
            self._open(*rgb.shape[:2])
        if rgb.shape[:2] != self._size:
            msg = f"video frames must all be {self._size[1]}x{self._size[0]}, got {rgb.shape[1]}x{rgb.shape[0]}"
            raise ConfigError(msg)
        h, w = self._size
        if h % 2 or w % 2:
            rgb = np.pad(rgb, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
        frame = self._av.VideoFrame.from_ndarray(rgb, format="rgb24")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.count += 1

    def close(self) -> None:
        if self._container is None:
            log.warning("no frame to write: %s not created", self.path)
            return
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
        self._container = None
        log.info("wrote %d frames to %s", self.count, self.path)


def save_png(path: str | Path, rgb: np.ndarray) -> Path:
    """One RGB picture as a PNG file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    require("PIL.Image", "writing a PNG").fromarray(np.ascontiguousarray(rgb, np.uint8)).save(path)
    return path


def open_sinks(video: str | Path | None = None, frames: str | Path | None = None, fps: float = 20.0) -> list:
    """The sinks a command line asked for (checks the optional packages before any work starts)."""
    sinks: list = []
    if video is not None:
        sinks.append(Mp4Writer(video, fps))
    if frames is not None:
        sinks.append(PngFrames(frames))
    return sinks

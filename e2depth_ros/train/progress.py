"""Live progress of a training run: a redrawn bar on a terminal, plain log lines otherwise.

On a TTY the bar (step, loss, samples/s, ETA) is redrawn in place on stderr at most
every ``min_interval_s``; log records printed meanwhile first clear the bar's line, so
they do not end up glued to it.  When stderr is not a terminal (a log file, CI, nohup)
there is no bar, and the trainer's per-``--log-every`` lines carry the same fields.
"""

from __future__ import annotations

import logging
import sys
import time
from typing import TextIO

__all__ = ["PROGRESS_CHOICES", "ProgressBar", "format_eta", "resolve_progress"]

PROGRESS_CHOICES = ("auto", "bar", "lines")


def resolve_progress(choice: str, stream: TextIO | None = None) -> str:
    """``bar`` or ``lines``: ``auto`` gives the bar only when ``stream`` (stderr) is a terminal."""
    stream = stream or sys.stderr
    if choice == "auto":
        return "bar" if hasattr(stream, "isatty") and stream.isatty() else "lines"
    return choice


def format_eta(seconds: float) -> str:
    if seconds != seconds or seconds == float("inf"):  # NaN or unknown
        return "?"
    s = round(seconds)
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}"


class _ClearLine(logging.Filter):
    """Wipes the bar's line before a record is written to the same stream."""

    def __init__(self, bar: ProgressBar) -> None:
        super().__init__()
        self.bar = bar

    def filter(self, record: logging.LogRecord) -> bool:
        self.bar.clear()
        return True


class ProgressBar:
    """``step/total [#####.....] loss 0.1234 12.3 samples/s ETA 0:01:02`` redrawn on one line."""

    def __init__(self, total: int, *, stream: TextIO | None = None, width: int = 24, min_interval_s: float = 0.2):
        self.total, self.width, self.min_interval_s = max(total, 1), width, min_interval_s
        self.stream = stream or sys.stderr
        self._last = 0.0
        self._shown = False
        self._filter = _ClearLine(self)
        self._handlers = [h for h in logging.getLogger().handlers if getattr(h, "stream", None) is self.stream]
        for h in self._handlers:
            h.addFilter(self._filter)

    def update(self, done: int, *, loss: float, samples_per_s: float, eta_s: float, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < self.min_interval_s and done < self.total:
            return
        self._last = now
        filled = int(self.width * min(done, self.total) / self.total)
        bar = "#" * filled + "." * (self.width - filled)
        text = f"{done}/{self.total} [{bar}] loss {loss:.4f} {samples_per_s:.1f} samples/s ETA {format_eta(eta_s)}"
        self.stream.write("\r\x1b[K" + text)
        self.stream.flush()
        self._shown = True

    def clear(self) -> None:
        if self._shown:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._shown = False

    def close(self) -> None:
        if self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False
        for h in self._handlers:
            h.removeFilter(self._filter)

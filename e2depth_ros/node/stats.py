"""Health of the node: one stats dict feeding ``~/stats`` (JSON), ``/diagnostics`` and a log line.

Timings (wall-clock ms): ``latency`` from the arrival of the event message that
closed a window to the depth publication; ``infer`` voxelization + network step;
``callback`` the subscription callback (decode, window, enqueue), which must stay
far below the message period.
"""

from __future__ import annotations

import json
import resource
import threading
from collections import deque
from dataclasses import asdict
from typing import TYPE_CHECKING

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from e2depth_ros.camera_mounting import REFUSED, WAITING

if TYPE_CHECKING:
    from e2depth_ros.node.inference_worker import WorkerCounters
    from e2depth_ros.pipeline import PipelineCounters

__all__ = ["Timings", "diagnostic_status", "log_line", "stats_dict", "stats_json"]


class Timings:
    """The last ``size`` samples (ms) of each named timing, thread-safe; p50/p99/max over them."""

    def __init__(self, size: int = 2000) -> None:
        self._size = size
        self._samples: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def add(self, name: str, ms: float) -> None:
        with self._lock:
            self._samples.setdefault(name, deque(maxlen=self._size)).append(ms)

    def summary(self, names: tuple[str, ...] = ("latency", "infer", "callback")) -> dict[str, float | None]:
        """``{name}_ms_p50``, ``_p99``, ``_max`` for each name (None before the first sample)."""
        out: dict[str, float | None] = {}
        for name in names:
            with self._lock:
                a = np.array(self._samples.get(name, ()), dtype=np.float64)
            for key, value in (("p50", 50), ("p99", 99), ("max", 100)):
                out[f"{name}_ms_{key}"] = round(float(np.percentile(a, value)), 3) if a.size else None
        return out


def _max_rss_mb() -> float:
    """Peak resident memory of this process (Linux reports ru_maxrss in KiB)."""
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)


def _rss_mb() -> float | None:
    """Current resident memory (Linux /proc); None where unavailable."""
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return round(pages * resource.getpagesize() / 2**20, 1)


def stats_dict(
    pipeline: PipelineCounters | None,
    worker: WorkerCounters,
    *,
    published: int,
    internal_errors: int,
    timings: dict[str, float | None],
    events_type: str,
    last_stamp_ns: int | None,
    uptime_s: float,
    camera: dict | None = None,
    lifecycle_state: str = "active",
    configure_error: str = "",
    model: dict | None = None,
) -> dict:
    """Everything a user or a test needs to see that the node is healthy (JSON-ready).

    ``camera``: the canonical-camera state (``CameraSetup.describe``: focal lengths, scale,
    network resolution), published as the ``camera`` entry.  ``lifecycle_state``: the
    managed node's state label (the plain node is always ``active``); ``configure_error``:
    why the last ``configure`` failed, empty after a successful one.  ``model``: the
    identity of the loaded network (``ModelIdentity.to_dict``: file, weights sha256,
    canonical focal length, precision path, device), empty while none is loaded.
    """
    counters = asdict(pipeline) if pipeline is not None else {}
    return {
        "lifecycle_state": lifecycle_state,
        "configure_error": configure_error,
        "model": model or {},
        "events_type": events_type,
        "camera": camera or {},
        **counters,
        "published": published,
        "inference_failures": worker.failed,
        "internal_errors": internal_errors,
        "backlog": worker.backlog,
        "max_backlog_seen": worker.max_backlog_seen,
        **timings,
        "last_stamp_ns": last_stamp_ns,
        "rss_mb": _rss_mb(),
        "max_rss_mb": _max_rss_mb(),
        "uptime_s": round(uptime_s, 3),
    }


def stats_json(stats: dict) -> str:
    return json.dumps(stats, sort_keys=True, allow_nan=False, default=str)


def diagnostic_status(stats: dict, previous: dict | None, *, name: str, hardware_id: str) -> DiagnosticStatus:
    """OK, or WARN when windows were dropped / messages were malformed since ``previous``, ERROR on failures.

    WARN too while ``ground_frame`` asks for a ground scale that is off: its mounting refused,
    or still waiting for /tf_static once windows flow (the depth keeps the network's scale).
    A managed node that is not active says so (OK: it was told to be), or ERROR with the
    reason after a failed ``configure``.
    """

    def grew(key: str) -> bool:
        return previous is not None and stats.get(key, 0) > previous.get(key, 0)

    state = stats.get("lifecycle_state", "active")
    level, message = DiagnosticStatus.OK, "running"
    mounting = stats.get("ground_mounting") or {}
    if not stats.get("windows"):
        level, message = DiagnosticStatus.WARN, "no event windows yet"
    elif mounting.get("state") in (WAITING, REFUSED):
        level, message = DiagnosticStatus.WARN, f"ground scale off ({mounting['state']}): {mounting.get('reason', '')}"
    if grew("windows_dropped"):
        level, message = DiagnosticStatus.WARN, "inference behind real time: windows dropped"
    elif grew("decode_errors"):
        level, message = DiagnosticStatus.WARN, "malformed event messages dropped"
    if grew("inference_failures") or grew("internal_errors"):
        level, message = DiagnosticStatus.ERROR, "inference or callback failures"
    if state != "active":
        level, message = DiagnosticStatus.OK, f"{state} (lifecycle)"
        if stats.get("configure_error"):
            level, message = DiagnosticStatus.ERROR, f"configure failed: {stats['configure_error']}"
    flat: dict = {}
    for key, value in stats.items():
        if isinstance(value, dict):  # one level of nesting (camera, resets_by_reason) as dotted keys
            flat.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            flat[key] = value
    values = [KeyValue(key=k, value=str(v)) for k, v in sorted(flat.items())]
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id, values=values)


def log_line(stats: dict, previous: dict | None, period_s: float) -> str:
    """One periodic line: rate, drops, latency, errors since the previous line."""

    def delta(key: str) -> int:
        return int(stats.get(key, 0)) - int((previous or {}).get(key, 0))

    lat50, lat99 = stats.get("latency_ms_p50"), stats.get("latency_ms_p99")
    latency = f"latency p50 {lat50:.1f} ms p99 {lat99:.1f} ms" if lat50 is not None else "no depth yet"
    return (
        f"{delta('published') / period_s:.1f} depth/s, {delta('windows_dropped')} windows dropped, "
        f"{delta('windows_held')} held (standstill), "
        f"{delta('decode_errors')} malformed messages, {delta('state_resets')} resets, {latency}, "
        f"backlog {stats.get('backlog', 0)}"
    )

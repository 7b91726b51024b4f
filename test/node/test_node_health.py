"""Stats, diagnostics levels, the log line and the QoS table."""

from __future__ import annotations

import json

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.qos import HistoryPolicy, ReliabilityPolicy

from e2depth_ros.errors import ConfigError
from e2depth_ros.node.inference_worker import WorkerCounters
from e2depth_ros.node.qos import events_qos, output_qos
from e2depth_ros.node.stats import Timings, diagnostic_status, log_line, stats_dict, stats_json
from e2depth_ros.pipeline import PipelineCounters


def _stats(**pipeline) -> dict:
    lat = Timings(size=4)
    for ms in (1.0, 2.0, 3.0, 4.0, 100.0):  # the window keeps the last 4
        lat.add("latency", ms)
        lat.add("infer", ms / 2)
    return stats_dict(
        PipelineCounters(**pipeline),
        WorkerCounters(submitted=5, processed=4, dropped=1, max_backlog_seen=2),
        published=4,
        internal_errors=0,
        timings=lat.summary(),
        events_type="dvs_msgs/msg/EventArray",
        last_stamp_ns=123,
        uptime_s=1.0,
    )


def test_stats_are_json_and_percentiles_cover_the_recent_window():
    s = _stats(windows=5, windows_inferred=4, windows_dropped=1, resets_by_reason={"time_gap": 1})
    back = json.loads(stats_json(s))
    assert back["windows"] == 5 and back["resets_by_reason"] == {"time_gap": 1} and back["published"] == 4
    assert back["latency_ms_p50"] == pytest.approx(3.5) and back["latency_ms_max"] == 100.0
    assert back["infer_ms_p50"] == pytest.approx(1.75) and back["callback_ms_p50"] is None
    assert back["max_backlog_seen"] == 2 and back["rss_mb"] > 0 and back["max_rss_mb"] >= back["rss_mb"] - 1


def test_diagnostics_level_follows_what_happened_since_the_previous_period():
    prev = _stats(windows=5)
    assert diagnostic_status(_stats(windows=9), prev, name="n", hardware_id="h").level == DiagnosticStatus.OK
    dropped = diagnostic_status(_stats(windows=9, windows_dropped=2), prev, name="n", hardware_id="h")
    assert dropped.level == DiagnosticStatus.WARN and "dropped" in dropped.message
    bad = diagnostic_status(_stats(windows=9, decode_errors=1), prev, name="n", hardware_id="h")
    assert bad.level == DiagnosticStatus.WARN and "malformed" in bad.message
    idle = diagnostic_status(_stats(), None, name="n", hardware_id="h")
    assert idle.level == DiagnosticStatus.WARN and {kv.key for kv in idle.values} >= {"published", "windows"}


@pytest.mark.parametrize(("state", "level"), [("resolved", DiagnosticStatus.OK), ("waiting", DiagnosticStatus.WARN),
                                              ("refused", DiagnosticStatus.WARN)])  # fmt: skip
def test_diagnostics_warn_while_the_ground_frame_gives_no_mounting(state: str, level: int):
    stats = {**_stats(windows=9), "ground_mounting": {"source": "tf", "state": state, "reason": "rolled +9.0 deg"}}
    status = diagnostic_status(stats, _stats(windows=5), name="n", hardware_id="h")
    assert status.level == level and (
        state == "resolved" or status.message == f"ground scale off ({state}): rolled +9.0 deg"
    )
    assert {kv.key: kv.value for kv in status.values}["ground_mounting.state"] == state
    assert diagnostic_status(
        {**stats, "windows_dropped": 2}, _stats(windows=5), name="n", hardware_id="h"
    ).message.startswith("inference behind")  # a drop is the more urgent news


def test_log_line_reports_rates_and_deltas():
    prev = _stats(windows=5, decode_errors=1)
    line = log_line(_stats(windows=9, decode_errors=3, windows_dropped=2), prev, period_s=2.0)
    assert "2 windows dropped" in line and "2 malformed messages" in line and "latency p50 3.5 ms" in line


def test_qos_table():
    q = events_qos()
    assert (q.reliability, q.history, q.depth) == (ReliabilityPolicy.BEST_EFFORT, HistoryPolicy.KEEP_LAST, 100)
    assert events_qos("reliable", 7).reliability == ReliabilityPolicy.RELIABLE
    assert output_qos().reliability == ReliabilityPolicy.RELIABLE
    with pytest.raises(ConfigError, match=r"reliability must be one of .* got 'fast'"):
        events_qos("fast")
    with pytest.raises(ConfigError, match="qos_depth must be >= 1, got 0"):
        events_qos(depth=0)


def _state(state: str, error: str = "", model: dict | None = None) -> dict:
    return stats_dict(
        None, WorkerCounters(), published=0, internal_errors=0, timings=Timings().summary(), events_type="",
        last_stamp_ns=None, uptime_s=0.0, lifecycle_state=state, configure_error=error, model=model,
    )  # fmt: skip


def test_diagnostics_carry_the_lifecycle_state_and_the_model_identity():
    model = {"file": "/m/e2depth.pt", "weights_sha256": "ab" * 32, "canonical_focal_px": 100.0, "precision": "fp32"}
    inactive = diagnostic_status(_state("inactive", model=model), None, name="n", hardware_id="h")
    assert inactive.level == DiagnosticStatus.OK and inactive.message == "inactive (lifecycle)"
    values = {kv.key: kv.value for kv in inactive.values}
    assert values["lifecycle_state"] == "inactive" and values["model.weights_sha256"] == "ab" * 32
    assert values["model.file"] == "/m/e2depth.pt" and values["model.canonical_focal_px"] == "100.0"
    reason = "/x.pt: checkpoint file not found"
    failed = diagnostic_status(_state("unconfigured", reason), None, name="n", hardware_id="h")
    assert failed.level == DiagnosticStatus.ERROR and failed.message == f"configure failed: {reason}"
    assert json.loads(stats_json(_state("unconfigured")))["model"] == {}

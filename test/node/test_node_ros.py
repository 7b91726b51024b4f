"""depth_node as a real process on loopback, fed by a real publisher process (node_harness.py).

Each node process is reused across a sequence of phases (stream, malformed input,
time jumps, reset service, burst); the harness records what the node published in
each phase and its ``~/stats`` once everything is accounted for.  Tiny sensor
(64 x 48) and a 4-channel random network keep the CPU load low.
"""

from __future__ import annotations

import pickle
import re
import signal
import struct
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from e2depth_ros.depth_encoding import DepthEncoding
from e2depth_ros.model import DepthEstimator, load_checkpoint
from e2depth_ros.pipeline import DepthPipeline
from e2depth_ros.types import EventBatch
from msg_adapters import DVS_EVENT_ARRAY, EVENT_PACKET, encode_event_array, encode_event_packet

pytestmark = [pytest.mark.ros, pytest.mark.slow]

HARNESS = Path(__file__).with_name("node_harness.py")
OFFICIAL_CHECKPOINT = Path(__file__).resolve().parents[1] / "data" / "official_fixture" / "official_full.pth.tar"
NODE = [sys.executable, "-m", "e2depth_ros.node.depth_node"]
MS = 1_000_000
T0 = 1_000_000_000
MSG_NS = 10 * MS
WINDOW_NS = 50 * MS
ENC = DepthEncoding()


def _start_node(ros_spawn, ns: str, checkpoint: Path, *params: str):
    """depth_node in namespace ``ns``, reading ``{ns}/events``, publishing stats every 0.1 s."""
    args = [*NODE, "--ros-args", "-r", f"__ns:={ns}", "-p", "num_threads:=1", "-p", "stats_period_s:=0.1"]
    for p in (f"checkpoint:={checkpoint}", f"events_topic:={ns}/events", *params):
        args += ["-p", p]
    return ros_spawn(args)


def _run_harness(ros_spawn, tmp_path: Path, plan: dict, timeout: float = 90.0) -> dict:
    plan_path, out_path = tmp_path / "plan.pkl", tmp_path / "result.pkl"
    plan_path.write_bytes(pickle.dumps(plan))
    harness = ros_spawn([sys.executable, HARNESS, plan_path, out_path])
    rc = harness.wait(timeout)
    result = pickle.loads(out_path.read_bytes())
    assert result["error"] is None and rc == 0, f"harness: {result['error']}\n{harness.output()}"
    return {p["name"]: p for p in result["phases"]}


def _stamps(phase: dict) -> list[int]:
    return [d["stamp_ns"] for d in phase["depth"]]


def _window_stamps(first_end_ns: int, n: int) -> list[int]:
    return [first_end_ns + k * WINDOW_NS for k in range(n)]


def _delta(phases: dict, name: str, prev: str, key: str) -> int:
    return phases[name]["stats"][key] - phases[prev]["stats"][key]


def _check_images(phase: dict, width: int, height: int, frame_id: str) -> None:
    for d in phase["depth"]:
        assert (d["encoding"], d["width"], d["height"], d["step"], d["is_bigendian"]) == (
            "32FC1",
            width,
            height,
            4 * width,
            0,
        )
        assert d["frame_id"] == frame_id
        finite = d["depth"][np.isfinite(d["depth"])]
        assert finite.size and finite.min() >= ENC.min_depth * (1 - 1e-6) and finite.max() <= ENC.max_depth


# ---- EventArray node ---------------------------------------------------------------------------


def _dvs_count_offset(frame_id: str) -> int:
    """Byte offset of the events count in a CDR dvs_msgs/EventArray (after stamp, frame_id, height, width)."""
    r = 8 + 4 + len(frame_id) + 1
    r = (r + 3) // 4 * 4
    return 4 + r + 8


def _dvs(scene, t0: int, duration_ms: int, seed: int = 0) -> tuple[EventBatch, list[bytes]]:
    batch = scene.moving_bar(t0, duration_ms * MS, seed=seed)
    return batch, [encode_event_array(b) for b in scene.split(batch, t0, MSG_NS)]


def test_event_array_node_streams_metric_depth_and_survives_bad_input(
    ros_spawn, unique_topic, tmp_path, scene, tiny_checkpoint
):
    ckpt = tiny_checkpoint
    _, stream = _dvs(scene, T0, 1000)
    # offline expectation for the NaN threshold: the same pipeline in this process
    offline = DepthPipeline(DepthEstimator(load_checkpoint(ckpt).model), events_type=DVS_EVENT_ARRAY)
    expected = [offline.infer(w) for raw in stream for w in offline.ingest(raw)]
    threshold = float(np.median(np.stack([f.depth_m for f in expected])))

    _, more = _dvs(scene, T0 + 1000 * MS, 500, seed=1)
    truncated = more[10][: len(more[10]) // 2]
    lying = bytearray(more[20])
    off = _dvs_count_offset("davis_left")
    struct.pack_into("<I", lying, off, struct.unpack_from("<I", lying, off)[0] + 1000)
    t_last = T0 + 1300 * MS
    outside = encode_event_array(
        EventBatch(
            np.arange(64, 70, dtype=np.uint16),
            np.zeros(6, np.uint16),
            np.full(6, t_last, np.int64),
            np.ones(6, np.int8),
            64,
            48,
            "davis_left",
        )
    )
    malformed = [*more[:15], truncated, *more[15:30], bytes(lying), outside, *more[30:]]
    _, jump = _dvs(scene, T0 + 10_000 * MS, 300, seed=2)
    _, loop = _dvs(scene, T0, 300, seed=3)
    _, after_reset = _dvs(scene, T0 + 300 * MS, 300, seed=4)
    burst_batch = scene.moving_bar(T0 + 600 * MS, 3000 * MS, seed=5)
    burst = [encode_event_array(burst_batch)]
    small = scene.moving_bar(T0 + 3600 * MS, 300 * MS, width=40, height=32, seed=6)
    resized = [encode_event_array(b) for b in scene.split(small, T0 + 3600 * MS, MSG_NS)]

    ns = unique_topic("dvs").rsplit("/", 1)[0]
    node = _start_node(
        ros_spawn,
        ns,
        ckpt,
        f"events_type:={DVS_EVENT_ARRAY}",
        "reliability:=reliable",
        "max_backlog_windows:=8",
        "reset_on_time_jump_s:=2.0",
        f"max_range_m:={threshold}",
        f"camera_info_topic:={ns}/camera_info_in",
    )
    plan = {
        "topic": f"{ns}/events",
        "type": DVS_EVENT_ARRAY,
        "node": f"{ns}/depth_node",
        "camera_info_topic": f"{ns}/camera_info_in",
        "width": 64,
        "height": 48,
        "phases": [
            {"name": "stream", "messages": stream, "period_s": 0.01},
            {"name": "malformed", "messages": malformed, "period_s": 0.01},
            {"name": "jump", "messages": jump, "period_s": 0.01},
            {"name": "loop", "messages": loop, "period_s": 0.01},
            {"name": "reset", "messages": after_reset, "period_s": 0.01, "reset_before": True},
            {"name": "burst", "messages": burst},
            {"name": "resize", "messages": resized, "period_s": 0.01},
        ],
    }
    phases = _run_harness(ros_spawn, tmp_path, plan)

    # stream: one image per 50 ms of event time, stamped at the window end (event time)
    s = phases["stream"]
    assert _stamps(s) == _window_stamps(T0 + WINDOW_NS, 19), s["stats"]
    _check_images(s, 64, 48, "davis_left")
    assert all(s["stats"][f"{k}_ms_p50"] is not None for k in ("latency", "infer", "callback"))
    # NaN exactly where the depth exceeds max_range_m; valid pixels equal the offline pipeline
    for got, exp in zip(s["depth"], expected[:19], strict=True):
        clear = np.abs(exp.depth_m - threshold) > 1e-3 * threshold
        np.testing.assert_array_equal(np.isnan(got["depth"])[clear], (exp.depth_m > threshold)[clear])
        valid = clear & (exp.depth_m <= threshold)
        np.testing.assert_allclose(got["depth"][valid], exp.depth_m[valid], rtol=1e-4)
        assert np.nanmax(got["depth"]) <= threshold

    # camera_info copied from camera_info_topic with the depth header (once the first one has arrived)
    for name in ("malformed", "jump", "burst"):
        p = phases[name]
        assert [(c["stamp_ns"], c["frame_id"], c["k"][0]) for c in p["camera_info"]] == [
            (d["stamp_ns"], d["frame_id"], 7.0) for d in p["depth"]
        ]

    # malformed: truncated + lying count counted and dropped, outside events dropped, stream continues
    m = phases["malformed"]
    assert _delta(phases, "malformed", "stream", "decode_errors") == 2
    assert _delta(phases, "malformed", "stream", "dropped_events") == 6
    assert _delta(phases, "malformed", "stream", "messages") == len(malformed)
    assert _stamps(m) == _window_stamps(T0 + 1000 * MS, 10), m["stats"]
    assert m["stats"]["internal_errors"] == 0 and m["stats"]["inference_failures"] == 0

    # jump forward by 8.5 s: the pending window closes, the state resets, windows realign
    j = phases["jump"]
    assert _stamps(j) == [T0 + 1500 * MS, *_window_stamps(T0 + 10_050 * MS, 5)], j["stats"]
    assert _delta(phases, "jump", "malformed", "state_resets") == 1
    assert j["stats"]["resets_by_reason"] == {"time_gap": 1}
    fresh = DepthPipeline(DepthEstimator(load_checkpoint(ckpt).model), events_type=DVS_EVENT_ARRAY)
    first = next(fresh.infer(w) for raw in jump for w in fresh.ingest(raw))
    got = j["depth"][1]["depth"]
    ok = np.isfinite(got)
    np.testing.assert_allclose(got[ok], first.depth_m[ok], rtol=1e-4)  # output of a fresh state

    # bag loop (time backwards), then the ~/reset service
    assert _stamps(phases["loop"]) == [T0 + 10_300 * MS, *_window_stamps(T0 + 50 * MS, 5)]
    assert phases["loop"]["stats"]["resets_by_reason"] == {"time_gap": 1, "time_backwards": 1}
    r = phases["reset"]
    assert r["reset_response"][0] is True
    assert _stamps(r) == _window_stamps(T0 + 350 * MS, 5)  # the partial window was dropped
    assert r["stats"]["resets_by_reason"] == {"time_gap": 1, "time_backwards": 1, "requested": 1}

    # burst: 60 windows at once; backlog bounded at 8, the oldest dropped, the newest kept
    b = phases["burst"]
    windows = _delta(phases, "burst", "reset", "windows")
    dropped = _delta(phases, "burst", "reset", "windows_dropped")
    assert windows == 60 and dropped > 0
    assert b["stats"]["max_backlog_seen"] == 8
    assert len(b["depth"]) == windows - dropped
    assert _stamps(b)[-1] == T0 + 3550 * MS
    assert b["stats"]["max_rss_mb"] - phases["stream"]["stats"]["max_rss_mb"] < 100

    # sensor size change: the pending 64 x 48 window closes, the state resets, the output follows the sensor
    z = phases["resize"]
    assert _stamps(z) == [T0 + 3600 * MS, *_window_stamps(T0 + 3650 * MS, 5)]
    assert [(d["width"], d["height"]) for d in z["depth"]] == [(64, 48)] + [(40, 32)] * 5
    _check_images({"depth": z["depth"][1:]}, 40, 32, "davis_left")
    assert z["stats"]["resets_by_reason"]["sensor_size"] == 1

    log = node.output()
    assert "recurrent state reset before window" in log and "event-time gap of 8.500 s" in log
    assert "event time went back" in log and "inference is behind real time" in log
    assert "malformed event message" in log and "Traceback" not in log
    assert "sensor size changed from (64, 48) to (40, 32)" in log and "camera_info is 64x48" in log
    node.proc.send_signal(signal.SIGTERM)
    assert node.wait(20) == 0, node.output()


# ---- EventPacket node --------------------------------------------------------------------------


def _no_event_mask(batch: EventBatch, stamp_ns: int) -> np.ndarray:
    sel = (batch.t >= stamp_ns - WINDOW_NS) & (batch.t < stamp_ns)
    hit = np.zeros((batch.height, batch.width), bool)
    hit[batch.y[sel], batch.x[sel]] = True
    return ~hit


def test_event_packet_node_auto_detects_and_decodes_several_encodings(
    ros_spawn, unique_topic, tmp_path, scene, write_calibration
):
    ckpt = OFFICIAL_CHECKPOINT  # the official training-checkpoint layout loads in the node too
    calib = write_calibration(tmp_path / "tiny.yaml", 64, 48)
    batch = scene.moving_bar(T0, 1300 * MS)
    parts = scene.split(batch, T0, MSG_NS)
    seq = iter(range(10**6))
    cmp_msgs = [encode_event_packet(b, "libcaer_cmp", seq=next(seq)) for b in parts[:50]]
    evt3_msgs = [encode_event_packet(b, "evt3", seq=next(seq)) for b in parts[50:100]]
    libcaer = [encode_event_packet(b, "libcaer", seq=next(seq)) for b in parts[100:]]
    unknown = libcaer[5].replace(b"libcaer\x00", b"unknown\x00", 1)
    wrong = bytearray(libcaer[10][:-1])  # libcaer payload one byte short of whole 8-byte events
    n = len(parts[110])
    struct.pack_into("<I", wrong, len(wrong) - (8 * n - 1) - 4, 8 * n - 1)
    out_ev = EventBatch(
        np.array([70, 80], np.uint16), np.array([1, 50], np.uint16), np.full(2, int(parts[115].t[-1]), np.int64),
        np.ones(2, np.int8), 64, 48, "cam",
    )  # fmt: skip
    outside = encode_event_packet(out_ev, "libcaer_cmp", seq=next(seq))
    bad = [
        *libcaer[:6],
        unknown,
        *libcaer[6:11],
        bytes(wrong),
        *libcaer[11:16],
        outside,
        libcaer[16][:40],
        *libcaer[16:],
    ]

    ns = unique_topic("packet").rsplit("/", 1)[0]
    node = _start_node(
        ros_spawn,
        ns,
        ckpt,
        "events_type:=auto",
        "frame_id:=tiny_optical_frame",
        f"camera_info_file:={calib}",
        "mask_no_events:=true",
        "max_backlog_windows:=16",  # no drops from load hiccups here: the policy is tested above
    )
    plan = {
        "topic": f"{ns}/events",
        "type": EVENT_PACKET,
        "node": f"{ns}/depth_node",
        "subscribe_color": True,
        "phases": [
            {"name": "libcaer_cmp", "messages": cmp_msgs, "period_s": 0.01},
            {"name": "evt3", "messages": evt3_msgs, "period_s": 0.01},
            {"name": "libcaer", "messages": bad, "period_s": 0.01},
        ],
    }
    phases = _run_harness(ros_spawn, tmp_path, plan)
    assert phases["libcaer"]["stats"]["events_type"] == EVENT_PACKET
    assert _stamps(phases["libcaer_cmp"]) == _window_stamps(T0 + WINDOW_NS, 9), phases["libcaer_cmp"]["stats"]
    assert _stamps(phases["evt3"]) == _window_stamps(T0 + 500 * MS, 10), phases["evt3"]["stats"]
    assert _stamps(phases["libcaer"]) == _window_stamps(T0 + 1000 * MS, 6), phases["libcaer"]["stats"]
    for name, phase in phases.items():
        _check_images(phase, 64, 48, "tiny_optical_frame")
        # NaN exactly at the pixels without events in the window (mask_no_events)
        for d in phase["depth"]:
            np.testing.assert_array_equal(np.isnan(d["depth"]), _no_event_mask(batch, d["stamp_ns"]), err_msg=name)
        # camera_info with the identical header, colour only while subscribed (the harness is)
        assert [(c["stamp_ns"], c["frame_id"]) for c in phase["camera_info"]] == [
            (d["stamp_ns"], d["frame_id"]) for d in phase["depth"]
        ]
        assert all((c["width"], c["height"], c["k"][0]) == (64, 48, 41.6) for c in phase["camera_info"])
        assert {c["stamp_ns"] for c in phase["color"]} <= set(_stamps(phase)) and phase["color"]
        assert all((c["encoding"], c["step"], c["nbytes"]) == ("rgb8", 192, 64 * 48 * 3) for c in phase["color"])
    stats = phases["libcaer"]["stats"]
    assert stats["decode_errors"] == 3  # unknown encoding, wrong payload size, truncated
    assert stats["dropped_events"] == 2 and stats["state_resets"] == 0
    diag = phases["libcaer"]["diagnostics"]
    assert [d["name"] for d in diag] == ["depth_node: depth"]
    assert int(diag[0]["values"]["decode_errors"]) <= 3 and int(diag[0]["values"]["published"]) > 0
    assert "detect its message type" in node.output()
    assert node.stop() == 0  # SIGINT


BEST_EFFORT_PUBLISHER = """
import sys, time, rclpy
from dvs_msgs.msg import EventArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
rclpy.init()
node = rclpy.create_node("best_effort_driver")
pub = node.create_publisher(EventArray, sys.argv[1], QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
end = time.monotonic() + 30
while time.monotonic() < end:
    pub.publish(EventArray())
    time.sleep(0.05)
"""


def test_incompatible_publisher_qos_is_reported(ros_spawn, unique_topic, tiny_checkpoint):
    ns = unique_topic("qos").rsplit("/", 1)[0]
    node = _start_node(ros_spawn, ns, tiny_checkpoint, f"events_type:={DVS_EVENT_ARRAY}", "reliability:=reliable")
    ros_spawn([sys.executable, "-c", BEST_EFFORT_PUBLISHER, f"{ns}/events"])
    line = node.wait_for("offers QoS incompatible", timeout=30)
    assert "RELIABILITY" in line and "reliability:=best_effort" in line
    assert node.stop() == 0


# ---- startup failures --------------------------------------------------------------------------


def test_bad_startup_exits_with_one_clear_line(ros_spawn, tmp_path, tiny_checkpoint):
    corrupt = tmp_path / "corrupt.pth.tar"
    corrupt.write_bytes(b"not a checkpoint at all")
    ckpt = tiny_checkpoint
    cases = {
        ("num_bins:=0",): r"parameter num_bins = 0 is outside \[1, 64\]",
        ("device:=tpu",): "parameter device = 'tpu'",
        (f"checkpoint:={tmp_path / 'missing.pth.tar'}",): r"missing\.pth\.tar",
        (f"checkpoint:={corrupt}",): r"corrupt\.pth\.tar",
        (f"checkpoint:={ckpt}", "num_bins:=3"): "num_bins = 3 does not match the checkpoint's 5",
    }
    if not torch.cuda.is_available():
        cases[(f"checkpoint:={ckpt}", "device:=cuda")] = "device 'cuda' requested but CUDA is not available"
    procs = {params: ros_spawn([*NODE, "--ros-args", *[x for p in params for x in ("-p", p)]]) for params in cases}
    for params, pattern in cases.items():
        proc = procs[params]
        assert proc.wait(180) == 2, proc.output()  # six fresh processes share two cores: allow for a loaded CI host
        out = proc.output()
        assert "Traceback" not in out, out
        errors = [line for line in out.splitlines() if line.startswith("depth_node: error:")]
        assert len(errors) == 1, out
        assert re.search(pattern, errors[0]), (pattern, errors[0])


def test_help_lists_the_parameters(capsys):
    from e2depth_ros.cli import main

    with pytest.raises(SystemExit) as info:
        main(["depth_node", "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert all(name in out for name in ("window_ms", "max_backlog_windows", "events_type", "reliability"))

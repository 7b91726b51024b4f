"""``e2depth bench --only node``: the depth node end to end, on loopback, at MVSEC-like rates.

A real ``depth_node`` process (346 x 260, 50 ms windows, the shipped checkpoint or
random weights of the official size) is fed ``dvs_msgs/msg/EventArray`` messages at
30 Hz (the rpg_dvs_ros default) carrying 0.3 and 1 M events/s, paced in real time.
Reported per rate:

- sustained depth images per second, against the real-time requirement (one per
  50 ms window, i.e. 20/s; ratio 1 = keeps up);
- windows dropped by the backlog policy;
- latency p50 / p99 from the *publish wall time of the message that closed the
  window* (the one carrying the first event at or after the window end) to the
  arrival of its depth image, both measured in this process on one clock.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from e2depth_ros.bench.result import Result

__all__ = ["run"]

log = logging.getLogger("e2depth.bench.node")

SECTION = "node"
WIDTH, HEIGHT = 346, 260
WINDOW_NS = 50_000_000
MESSAGE_HZ = 30.0
RATES_EV_S = (300_000, 1_000_000)
_REPO = Path(__file__).resolve().parents[2]


@contextmanager
def _node_process(env: dict[str, str], device: str, ns: str):
    args = [
        sys.executable, "-m", "e2depth_ros.node.depth_node", "--ros-args", "-r", f"__ns:={ns}",
        "-p", "allow_random_weights:=true", "-p", f"device:={device}", "-p", f"events_topic:={ns}/events",
        "-p", "events_type:=dvs_msgs/msg/EventArray", "-p", f"width:={WIDTH}", "-p", f"height:={HEIGHT}",
        "-p", "stats_period_s:=0.5", "-p", "reliability:=reliable",
    ]  # fmt: skip
    proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _messages(rate: float, t0_ns: int, duration_s: float, rng: np.random.Generator) -> list[tuple[int, bytes]]:
    """(last event time ns, CDR bytes) for 30 Hz messages of uniformly random events at ``rate`` ev/s."""
    from e2depth_ros.types import EventBatch
    from msg_adapters import encode_event_array

    period_ns = round(1e9 / MESSAGE_HZ)
    per_msg = round(rate / MESSAGE_HZ)
    out = []
    for k in range(round(duration_s * MESSAGE_HZ)):
        start = t0_ns + k * period_ns
        t = start + np.sort(rng.integers(0, period_ns, per_msg)).astype(np.int64)
        batch = EventBatch(
            rng.integers(0, WIDTH, per_msg).astype(np.uint16),
            rng.integers(0, HEIGHT, per_msg).astype(np.uint16),
            t,
            np.where(rng.random(per_msg) < 0.5, -1, 1).astype(np.int8),
            WIDTH,
            HEIGHT,
            "davis_left",
        )
        out.append((int(t[-1]), encode_event_array(batch)))
    return out


class _Listener:
    """Publishes paced event messages and records depth arrivals and node stats (monotonic ns)."""

    def __init__(self, ns: str, domain_id: int) -> None:
        import rclpy
        from dvs_msgs.msg import EventArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image
        from std_msgs.msg import String

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("bench_node_listener", context=self.context)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.node.create_publisher(EventArray, f"{ns}/events", qos)
        self.lock = threading.Lock()
        self.arrivals: list[tuple[int, int]] = []
        self.stats: dict = {}
        self.node.create_subscription(Image, f"{ns}/depth_node/depth", self._on_depth, qos)
        self.node.create_subscription(String, f"{ns}/depth_node/stats", self._on_stats, qos)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_depth(self, msg) -> None:
        now = time.monotonic_ns()
        with self.lock:
            self.arrivals.append((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, now))

    def _on_stats(self, msg) -> None:
        with self.lock:
            self.stats = json.loads(msg.data)

    def connected(self, depth_topic: str) -> bool:
        return self.pub.get_subscription_count() > 0 and self.node.count_publishers(depth_topic) > 0

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _stream(listener: _Listener, messages: list[tuple[int, bytes]]) -> list[tuple[int, int]]:
    """Publish in real time (each message when its last event 'happens'); (last event ns, publish ns)."""
    t0 = messages[0][0]
    start = time.monotonic_ns()
    sent = []
    for last_ns, raw in messages:
        delay = (start + (last_ns - t0)) - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay / 1e9)
        sent.append((last_ns, time.monotonic_ns()))
        listener.pub.publish(raw)
    return sent


def _wait_drained(listener: _Listener, timeout_s: float) -> None:
    """Until fresh node stats show an empty backlog with every window inferred or dropped."""
    time.sleep(0.6)  # > one stats period, so the stats seen below postdate the last message
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with listener.lock:
            s = dict(listener.stats)
        if s.get("backlog") == 0 and s.get("windows") == s.get("windows_inferred", 0) + s.get("windows_dropped", 0):
            return
        time.sleep(0.1)


def _latencies_ms(arrivals: list[tuple[int, int]], sent: list[tuple[int, int]]) -> np.ndarray:
    """Per depth image: arrival - publish time of the first message with an event at or after the window end."""
    last = np.array([s[0] for s in sent], np.int64)
    pub = np.array([s[1] for s in sent], np.int64)
    out = []
    for stamp, arrived in arrivals:
        i = int(np.searchsorted(last, stamp, side="left"))
        if i < len(last):
            out.append((arrived - pub[i]) / 1e6)
    return np.array(out, np.float64)


def _measure(listener: _Listener, rate: float, t0_ns: int, duration_s: float, device: str) -> list[Result]:
    rng = np.random.default_rng(int(rate))
    messages = _messages(rate, t0_ns, duration_s, rng)
    with listener.lock:
        before = dict(listener.stats)
        listener.arrivals.clear()
    sent = _stream(listener, messages)
    _wait_drained(listener, timeout_s=15.0)
    with listener.lock:
        # a window ending at or before this segment's first event belongs to the previous segment
        arrivals = [a for a in listener.arrivals if a[0] > t0_ns]
        after = dict(listener.stats)
    wall_s = (sent[-1][1] - sent[0][1]) / 1e9
    lat = _latencies_ms(arrivals, sent)
    dropped = int(after.get("windows_dropped", 0)) - int(before.get("windows_dropped", 0))
    windows = int(after.get("windows", 0)) - int(before.get("windows", 0))
    rate_name = f"{rate / 1e6:g} Mev/s"
    required = 1e9 / WINDOW_NS
    achieved = len(arrivals) / wall_s if wall_s > 0 else 0.0
    extra = {"device": device, "windows": windows, "images": len(arrivals), "wall_s": round(wall_s, 2)}
    results = [
        Result(SECTION, f"depth images/s at {rate_name}", achieved, "1/s", required, "real time (50 ms windows)",
               achieved / required, extra),
        Result(SECTION, f"windows dropped at {rate_name}", float(dropped), "windows", extra={"of": windows}),
    ]  # fmt: skip
    if lat.size:
        for q in (50, 99):
            results.append(Result(SECTION, f"latency p{q} at {rate_name}", float(np.percentile(lat, q)), "ms"))
    return results


def run(quick: bool) -> list[Result]:
    """Start a node, stream both rates into it, return the measured lines."""
    try:
        import dvs_msgs.msg  # noqa: F401 - the bench needs the interface package
        import torch
    except ImportError as err:
        log.warning("node bench skipped: %s", err)
        return []
    device = "cuda" if torch.cuda.is_available() else "cpu"
    duration_s = 3.0 if quick else 10.0
    domain_id = 1 + os.getpid() % 101
    ns = f"/e2d_bench_{os.getpid()}"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(_REPO), env.get("PYTHONPATH")]))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    results: list[Result] = []
    with _node_process(env, device, ns) as proc:
        listener = _Listener(ns, domain_id)
        try:
            deadline = time.monotonic() + 60
            while not listener.connected(f"{ns}/depth_node/depth"):
                if proc.poll() is not None or time.monotonic() > deadline:
                    log.warning("node bench: the node did not start: %s", (proc.stderr.read() or "")[-2000:])
                    return []
                time.sleep(0.1)
            t0 = 1_000_000_000
            _measure(listener, RATES_EV_S[0], t0, 1.0, device)  # warm-up, not reported
            t0 += 1_000_000_000
            for rate in RATES_EV_S:
                results += _measure(listener, rate, t0, duration_s, device)
                t0 += round(duration_s * 1e9)
        finally:
            listener.close()
    return results

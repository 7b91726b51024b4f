"""``e2depth bench --only node``: the depth node end to end, on loopback, at MVSEC-like rates.

A real ``depth_node`` process (346 x 260, 50 ms windows) is fed
``dvs_msgs/msg/EventArray`` messages at 30 Hz (the rpg_dvs_ros default) carrying
0.3 and 1 M events/s, paced in real time.  Configurations (one node process each,
run one after the other in the same bench run so that the shared CPU's load hits
them alike):

- ``shipped fp32``: the shipped checkpoint with the parameter defaults
  (``precision: fp32``, torch's default thread count), the reference; both ``shipped``
  configurations set ``focal_px: 223`` (what an MVSEC camera_info gives), so the network
  runs in the model's canonical camera as it would on a DAVIS346;
- ``shipped``: the shipped checkpoint with the ``params/davis346.yaml``
  performance settings (``precision: auto``, ``num_threads: 0``: threads by precision);
- ``official``: random weights of the official size (base 32) at the precision
  chosen by :func:`official_precision` (``E2DEPTH_BENCH_PRECISION`` overrides it).

Reported per configuration and rate:

- sustained depth images per second, against the real-time requirement (one per
  50 ms window, i.e. 20/s; ratio 1 = keeps up);
- windows dropped by the backlog policy;
- latency p50 / p99 from the *publish wall time of the message that closed the
  window* (the one carrying the first event at or after the window end) to the
  arrival of its depth image, both measured in this process on one clock; the
  extras add the node's own ``infer_ms_p50`` and ``latency_ms_p50`` (message
  arrival to depth publication, from ``~/stats``).

Fairness: this process shares the CPU with the node, so it does as little as
possible while streaming.  Messages are serialized before the clock starts and
published as CDR bytes; depth images are received raw and only their header
stamp is read (no 360 KB Python message per image); the listener executor
sleeps in ``rcl_wait`` between messages.
"""

from __future__ import annotations

import json
import logging
import os
import struct
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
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
#: an MVSEC-like DAVIS346 (what its camera_info says): the shipped model runs in its canonical camera
DAVIS346_FOCAL_PX = "223.0"
#: a cold torch.compile of the official-size network takes minutes on 2 busy cores (cached afterwards)
_START_TIMEOUT_S = 600.0
_REPO = Path(__file__).resolve().parents[2]


_STAMP = struct.Struct("<iI")  # CDR: 4-byte encapsulation header, then header.stamp (int32 sec, uint32 nanosec)


@dataclass(frozen=True, slots=True)
class NodeSetup:
    """One node configuration of the bench: a label and its extra ``-p name:=value`` parameters."""

    label: str
    params: dict[str, str] = field(default_factory=dict)
    official_size: bool = False


def official_precision(device: str) -> str:
    """The precision the ``official`` configuration runs: the fastest accurate path available here.

    ``E2DEPTH_BENCH_PRECISION`` wins when set.  Otherwise, on a CPU, ``int8-compile``
    where oneDNN int8 and native bf16 exist (the fastest path of ``e2depth bench --only model``;
    its accuracy caveat concerns trained weights, and these are random), else the
    node's ``auto`` rule (:func:`e2depth_ros.model.precision.resolve_precision`).
    Paths with calibrated int8 scales are not candidates: the node does not calibrate.
    """
    from e2depth_ros.model.backends import BACKENDS
    from e2depth_ros.model.fast import int8_available
    from e2depth_ros.model.precision import AUTO, cpu_has_native_bf16, resolve_precision

    chosen = os.environ.get("E2DEPTH_BENCH_PRECISION")
    if chosen:
        return resolve_precision(chosen, device)
    # int8-compile keeps bf16 around its int8 gates: without native bf16 it is emulated (and compiles
    # for many minutes), so such a CPU runs the auto rule's fp32
    if device == "cpu" and "int8-compile" in BACKENDS and int8_available() and cpu_has_native_bf16():
        return "int8-compile"
    return resolve_precision(AUTO, device)


def setups(device: str) -> list[NodeSetup]:
    """The configurations :func:`run` measures (see the module docstring)."""
    return [
        NodeSetup("shipped", {"precision": "fp32", "focal_px": DAVIS346_FOCAL_PX}),
        NodeSetup("shipped", {"precision": "auto", "num_threads": "0", "focal_px": DAVIS346_FOCAL_PX}),
        NodeSetup("official", {"precision": official_precision(device), "num_threads": "1"}, official_size=True),
    ]


def depth_stamp_ns(raw: bytes) -> int:
    """``header.stamp`` (ns) of a serialized ``sensor_msgs/Image`` (little-endian CDR), without deserializing it."""
    sec, nanosec = _STAMP.unpack_from(raw, 4)
    return sec * 1_000_000_000 + nanosec


def _write_official_checkpoint(path: Path) -> Path:
    """Seeded random weights of the official size (base 32), as a checkpoint the node can load."""
    import torch

    from e2depth_ros.model import E2DepthNet, ModelConfig, save_checkpoint

    torch.manual_seed(0)
    save_checkpoint(path, E2DepthNet(ModelConfig(base_num_channels=32)), meta={"data": "random (node bench)"})
    return path


@contextmanager
def _node_process(env: dict[str, str], device: str, ns: str, params: dict[str, str], log_path: Path):
    args = [
        sys.executable, "-m", "e2depth_ros.node.depth_node", "--ros-args", "-r", f"__ns:={ns}",
        "-p", "allow_random_weights:=true", "-p", f"device:={device}", "-p", f"events_topic:={ns}/events",
        "-p", "events_type:=dvs_msgs/msg/EventArray", "-p", f"width:={WIDTH}", "-p", f"height:={HEIGHT}",
        "-p", "stats_period_s:=0.5", "-p", "reliability:=reliable",
    ]  # fmt: skip
    for name, value in params.items():
        args += ["-p", f"{name}:={value}"]
    # stderr goes to a file: an unread pipe would fill up and block the node's logging
    with open(log_path, "w") as stderr:
        proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=stderr, text=True)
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
        self.node.create_subscription(Image, f"{ns}/depth_node/depth", self._on_depth, qos, raw=True)
        self.node.create_subscription(String, f"{ns}/depth_node/stats", self._on_stats, qos)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_depth(self, raw: bytes) -> None:
        now = time.monotonic_ns()
        with self.lock:
            self.arrivals.append((depth_stamp_ns(raw), now))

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


def _measure(listener: _Listener, rate: float, t0_ns: int, duration_s: float, device: str, label: str) -> list[Result]:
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
    tag = f"{rate / 1e6:g} Mev/s [{label}]"
    required = 1e9 / WINDOW_NS
    achieved = len(arrivals) / wall_s if wall_s > 0 else 0.0
    extra = {
        "device": device,
        "windows": windows,
        "images": len(arrivals),
        "wall_s": round(wall_s, 2),
        "node_infer_ms_p50": after.get("infer_ms_p50"),
        "node_latency_ms_p50": after.get("latency_ms_p50"),
    }
    results = [
        Result(SECTION, f"depth images/s at {tag}", achieved, "1/s", required, "real time (50 ms windows)",
               achieved / required, extra),
        Result(SECTION, f"windows dropped at {tag}", float(dropped), "windows", extra={"of": windows}),
    ]  # fmt: skip
    if lat.size:
        for q in (50, 99):
            results.append(Result(SECTION, f"latency p{q} at {tag}", float(np.percentile(lat, q)), "ms"))
    return results


def _run_setup(setup: NodeSetup, device: str, duration_s: float, workdir: Path) -> list[Result]:
    """Start one node, stream a warm-up then both rates into it, return the measured lines."""
    from e2depth_ros.model.precision import resolve_precision

    params = dict(setup.params)
    if setup.official_size:
        params["checkpoint"] = str(_write_official_checkpoint(workdir / "official_random_base32.pt"))
    domain_id = 1 + os.getpid() % 101
    ns = f"/e2d_bench_{os.getpid()}"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(_REPO), env.get("PYTHONPATH")]))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    label = f"{setup.label} {resolve_precision(params.get('precision', 'fp32'), device)}"
    log_path = workdir / f"node_{label.replace(' ', '_')}.log"
    results: list[Result] = []
    with _node_process(env, device, ns, params, log_path) as proc:
        listener = _Listener(ns, domain_id)
        try:
            deadline = time.monotonic() + _START_TIMEOUT_S
            while not listener.connected(f"{ns}/depth_node/depth"):
                if proc.poll() is not None or time.monotonic() > deadline:
                    log.warning("node bench [%s]: the node did not start: %s", label, log_path.read_text()[-2000:])
                    return []
                time.sleep(0.1)
            t0 = 1_000_000_000
            _measure(listener, RATES_EV_S[0], t0, 1.0, device, label)  # warm-up, not reported
            t0 += 1_000_000_000
            for rate in RATES_EV_S:
                results += _measure(listener, rate, t0, duration_s, device, label)
                t0 += round(duration_s * 1e9)
        finally:
            listener.close()
    return results


def run(quick: bool) -> list[Result]:
    """Measure every configuration of :func:`setups` (see the module docstring)."""
    try:
        import dvs_msgs.msg  # noqa: F401 - the bench needs the interface package
        import torch
    except ImportError as err:
        log.warning("node bench skipped: %s", err)
        return []
    device = "cuda" if torch.cuda.is_available() else "cpu"
    duration_s = 3.0 if quick else 10.0
    results: list[Result] = []
    with tempfile.TemporaryDirectory(prefix="e2depth_bench_node_") as tmp:
        for setup in setups(device):
            results += _run_setup(setup, device, duration_s, Path(tmp))
    return results

"""Publisher + listener process for the depth_node tests (run as a script, not collected by pytest).

``python node_harness.py PLAN.pkl OUT.pkl``.  The plan (a pickled dict) names the
events topic and type, the node's fully qualified name and a list of phases, each a
list of serialized event messages (CDR bytes, possibly malformed on purpose) with a
publishing period; ``ready_when`` names stats entries to wait for before the first phase.
For every phase the harness optionally calls ``~/reset``, publishes, then waits until the
node has settled (its ``~/stats`` account for every message and window, and every published
depth image has arrived), and records what the node published during the phase.  The result
is pickled to OUT.pkl.
"""

from __future__ import annotations

import importlib
import json
import pickle
import sys
import threading
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

CLASSES = {
    "dvs_msgs/msg/EventArray": ("dvs_msgs.msg", "EventArray"),
    "event_camera_msgs/msg/EventPacket": ("event_camera_msgs.msg", "EventPacket"),
}


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class Harness(Node):
    def __init__(self, plan: dict) -> None:
        super().__init__("node_test_harness")
        module, cls = CLASSES[plan["type"]]
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(getattr(importlib.import_module(module), cls), plan["topic"], reliable)
        node = plan["node"]
        self.lock = threading.Lock()
        self.phase = 0
        self.depth: dict[int, list] = {}
        self.info: dict[int, list] = {}
        self.color: dict[int, list] = {}
        self.stats: list[tuple[float, dict]] = []
        self.create_subscription(Image, f"{node}/depth", self.on_depth, reliable)
        self.create_subscription(CameraInfo, f"{node}/camera_info", self.on_info, reliable)
        if plan.get("subscribe_color"):
            self.create_subscription(Image, f"{node}/depth_color", self.on_color, reliable)
        self.points: dict[int, list] = {}
        if plan.get("subscribe_points"):
            self.create_subscription(PointCloud2, f"{node}/points", self.on_points, reliable)
        self.create_subscription(String, f"{node}/stats", self.on_stats, reliable)
        self.diagnostics: list[dict] = []
        self.create_subscription(DiagnosticArray, "/diagnostics", self.on_diagnostics, reliable)
        self.reset_client = self.create_client(Trigger, f"{node}/reset")
        self.info_pub = None
        if plan.get("camera_info_topic"):
            self.info_pub = self.create_publisher(CameraInfo, plan["camera_info_topic"], reliable)

    def on_depth(self, msg: Image) -> None:
        data = np.frombuffer(bytes(msg.data), "<f4").copy()
        rec = {
            "stamp_ns": _ns(msg.header.stamp),
            "frame_id": msg.header.frame_id,
            "height": msg.height,
            "width": msg.width,
            "encoding": msg.encoding,
            "step": msg.step,
            "is_bigendian": msg.is_bigendian,
            "depth": data.reshape(msg.height, msg.width) if data.size == msg.height * msg.width else data,
        }
        with self.lock:
            self.depth.setdefault(self.phase, []).append(rec)

    def on_info(self, msg: CameraInfo) -> None:
        with self.lock:
            self.info.setdefault(self.phase, []).append(
                {
                    "stamp_ns": _ns(msg.header.stamp),
                    "frame_id": msg.header.frame_id,
                    "width": msg.width,
                    "height": msg.height,
                    "k": list(msg.k),
                }
            )

    def on_color(self, msg: Image) -> None:
        with self.lock:
            self.color.setdefault(self.phase, []).append(
                {
                    "stamp_ns": _ns(msg.header.stamp),
                    "encoding": msg.encoding,
                    "width": msg.width,
                    "height": msg.height,
                    "step": msg.step,
                    "nbytes": len(msg.data),
                }
            )

    def on_points(self, msg: PointCloud2) -> None:
        with self.lock:
            self.points.setdefault(self.phase, []).append(
                {
                    "stamp_ns": _ns(msg.header.stamp),
                    "height": msg.height,
                    "width": msg.width,
                    "fields": [f.name for f in msg.fields],
                    "is_dense": msg.is_dense,
                    "points": np.frombuffer(bytes(msg.data), "<f4").reshape(msg.height * msg.width, -1).copy(),
                }
            )

    def on_stats(self, msg: String) -> None:
        with self.lock:
            self.stats.append((time.monotonic(), json.loads(msg.data)))

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        with self.lock:
            self.diagnostics = [
                {"name": s.name, "level": int.from_bytes(s.level), "message": s.message,
                 "values": {kv.key: kv.value for kv in s.values}, "stamp_ns": _ns(msg.header.stamp)}
                for s in msg.status
            ]  # fmt: skip

    def received(self) -> int:
        with self.lock:
            return sum(len(v) for v in self.depth.values())

    def latest_stats(self, after: float) -> dict | None:
        with self.lock:
            fresh = [s for t, s in self.stats if t > after]
        return fresh[-1] if fresh else None


def wait_until(cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return False


def _shows(stats: dict | None, wanted: dict) -> bool:
    """``stats`` has every entry of ``wanted`` (nested dicts: every entry of theirs)."""
    return stats is not None and all(
        _shows(stats.get(k), v) if isinstance(v, dict) else stats.get(k) == v for k, v in wanted.items()
    )


def wait_settled(h: Harness, sent: int, since: float, timeout: float) -> dict | None:
    """The first fresh stats that account for every sent message and window, and whose images all arrived."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = h.latest_stats(since)
        if (
            s is not None
            and s.get("messages", 0) >= sent
            and s["backlog"] == 0
            and s["windows"] == s["windows_inferred"] + s["windows_dropped"] + s["inference_failures"]
            and h.received() >= s["published"]
        ):
            return s
        time.sleep(0.02)
    return None


def main(argv: list[str]) -> int:
    plan = pickle.loads(open(argv[0], "rb").read())  # noqa: SIM115 - test-internal file
    rclpy.init()
    h = Harness(plan)
    executor = SingleThreadedExecutor()
    executor.add_node(h)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    out: dict = {"phases": [], "error": None}
    try:
        if not wait_until(
            lambda: h.pub.get_subscription_count() > 0 and h.count_publishers(f"{plan['node']}/depth") > 0,
            plan.get("connect_timeout", 30.0),
        ):
            out["error"] = "the node never subscribed to the events topic"
            return 1
        time.sleep(0.3)  # let the remaining endpoints (stats, camera_info) match as well
        # e.g. {"ground_mounting": {"state": "resolved"}}: the node's stats must show these entries first
        ready = plan.get("ready_when", {})
        if ready and not wait_until(lambda: _shows(h.latest_stats(0.0), ready), plan.get("connect_timeout", 30.0)):
            out["error"] = f"the node's stats never showed {ready}: {h.latest_stats(0.0)}"
            return 1
        sent = 0
        k_matrix = [float(v) for v in plan.get("camera_k", [7.0] * 9)]
        for index, phase in enumerate(plan["phases"]):
            with h.lock:
                h.phase = index
            if h.info_pub is not None:  # a camera driver's CameraInfo, for the node's camera_info_topic
                for _ in range(3):
                    h.info_pub.publish(CameraInfo(width=plan["width"], height=plan["height"], k=k_matrix))
                    time.sleep(0.02)
            if phase.get("reset_before"):
                if not h.reset_client.wait_for_service(timeout_sec=10.0):
                    out["error"] = "~/reset service not available"
                    return 1
                future = h.reset_client.call_async(Trigger.Request())
                wait_until(future.done, 10.0)
                phase_reset = future.result()
            else:
                phase_reset = None
            start = time.monotonic()
            for raw in phase["messages"]:
                h.pub.publish(raw)
                sent += 1
                if phase.get("period_s"):
                    time.sleep(phase["period_s"])
            published_at = time.monotonic()
            stats = wait_settled(h, sent, published_at, phase.get("settle_timeout", 30.0))
            ok = stats is not None
            with h.lock:
                out["phases"].append(
                    {
                        "name": phase["name"],
                        "settled": ok,
                        "sent": sent,
                        "stats": stats or h.latest_stats(0.0),
                        "publish_s": published_at - start,
                        "reset_response": None if phase_reset is None else (phase_reset.success, phase_reset.message),
                        "depth": h.depth.get(index, []),
                        "camera_info": h.info.get(index, []),
                        "color": h.color.get(index, []),
                        "points": h.points.get(index, []),
                        "diagnostics": h.diagnostics,
                    }
                )
            if not ok:
                out["error"] = f"phase {phase['name']!r} did not settle"
                break
    finally:
        with open(argv[1], "wb") as fh:
            pickle.dump(out, fh)
        executor.shutdown(timeout_sec=2.0)
        spinner.join(timeout=5.0)
        h.destroy_node()
        rclpy.try_shutdown()
    return 0 if out["error"] is None else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

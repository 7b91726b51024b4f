"""A lifecycle manager + publisher + listener process for the depth_lifecycle_node test (a script, not collected).

``python lifecycle_driver.py PLAN.pkl OUT.pkl``.  It drives the node only through its
real services (``lifecycle_msgs/srv/ChangeState`` and ``GetState``, ``rcl_interfaces``
``SetParameters``), publishes the plan's serialized event messages while the node is in
each state, and records what came back: transition results, states, parameter results,
``~/stats``, ``/diagnostics``, depth images and point clouds.  The test asserts on them.
"""

from __future__ import annotations

import json
import pickle
import sys
import threading
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from dvs_msgs.msg import EventArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, PointCloud2
from std_msgs.msg import String

TIMEOUT_S = 60.0


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class Driver(Node):
    def __init__(self, node: str, topic: str) -> None:
        super().__init__("lifecycle_test_driver")
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.lock = threading.Lock()
        self.depth: list[dict] = []
        self.points: list[dict] = []
        self.stats: list[tuple[float, dict]] = []
        self.diagnostics: list[tuple[float, dict]] = []
        self.pub = self.create_publisher(EventArray, topic, reliable)
        self.create_subscription(Image, f"{node}/depth", self.on_depth, reliable)
        self.create_subscription(String, f"{node}/stats", self.on_stats, reliable)
        self.create_subscription(DiagnosticArray, "/diagnostics", self.on_diagnostics, reliable)
        self.change = self.create_client(ChangeState, f"{node}/change_state")
        self.get = self.create_client(GetState, f"{node}/get_state")
        self.set_params = self.create_client(SetParameters, f"{node}/set_parameters")
        self.node = node
        self.points_sub = None

    def on_depth(self, msg: Image) -> None:
        depth = np.frombuffer(bytes(msg.data), "<f4").reshape(msg.height, msg.width).copy()
        with self.lock:
            self.depth.append({"stamp_ns": _ns(msg.header.stamp), "depth": depth})

    def on_points(self, msg: PointCloud2) -> None:
        with self.lock:
            self.points.append({
                "stamp_ns": _ns(msg.header.stamp), "frame_id": msg.header.frame_id,
                "height": msg.height, "width": msg.width, "point_step": msg.point_step, "row_step": msg.row_step,
                "is_dense": msg.is_dense, "fields": [(f.name, f.offset, f.datatype, f.count) for f in msg.fields],
                "data": bytes(msg.data),
            })  # fmt: skip

    def on_stats(self, msg: String) -> None:
        with self.lock:
            self.stats.append((time.monotonic(), json.loads(msg.data)))

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            if s.name.startswith("depth_node"):
                entry = {"level": int.from_bytes(s.level), "message": s.message,
                         "values": {kv.key: kv.value for kv in s.values}}  # fmt: skip
                with self.lock:
                    self.diagnostics.append((time.monotonic(), entry))

    def subscribe_points(self) -> None:
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.points_sub = self.create_subscription(PointCloud2, f"{self.node}/points", self.on_points, reliable)


def wait_until(cond, timeout: float = TIMEOUT_S) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return False


def call(client, request):
    if not client.wait_for_service(timeout_sec=TIMEOUT_S):
        raise RuntimeError(f"service {client.srv_name} not available")
    future = client.call_async(request)
    if not wait_until(future.done):
        raise RuntimeError(f"no answer from {client.srv_name}")
    return future.result()


def main(argv: list[str]) -> int:
    plan = pickle.loads(open(argv[0], "rb").read())  # noqa: SIM115 - test-internal file
    rclpy.init()
    d = Driver(plan["node"], plan["topic"])
    executor = SingleThreadedExecutor()
    executor.add_node(d)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    out: dict = {"steps": [], "error": None}
    streams = iter(plan["streams"])

    def state() -> str:
        return call(d.get, GetState.Request()).current_state.label

    def fresh_stats(cond) -> dict | None:
        """The first ~/stats published from now on that satisfies ``cond``."""
        since = time.monotonic()
        found: list[dict] = []

        def check() -> bool:
            with d.lock:
                found.extend(s for t, s in d.stats if t > since and cond(s))
            return bool(found)

        return found[0] if wait_until(check) else None

    def fresh_diagnostic() -> dict | None:
        since = time.monotonic()
        wait_until(lambda: any(t > since for t, _ in d.diagnostics))
        with d.lock:
            fresh = [e for t, e in d.diagnostics if t > since]
        return fresh[0] if fresh else None

    def transition(name: str, transition_id: int) -> None:
        ok = call(d.change, ChangeState.Request(transition=Transition(id=transition_id))).success
        out["steps"].append({"step": name, "success": ok, "state": state()})

    def set_param(name: str, value) -> None:
        result = call(d.set_params, SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
        out["steps"].append({"step": f"set {name}", "success": result.results[0].successful,
                             "reason": result.results[0].reason})  # fmt: skip

    def stream(name: str, subscribed: bool) -> None:
        """Publish the next stream; while subscribed, wait until every window's depth (and points) arrived."""
        messages, n_windows = next(streams)
        with d.lock:
            depth_before, points_before = len(d.depth), len(d.points)
        connected = wait_until(lambda: d.pub.get_subscription_count() > 0, 20.0 if subscribed else 1.0)
        for raw in messages:
            d.pub.publish(raw)
            time.sleep(0.005)
        want_points = d.points_sub is not None
        if subscribed:
            wait_until(lambda: len(d.depth) - depth_before >= n_windows
                       and (not want_points or len(d.points) - points_before >= n_windows))  # fmt: skip
        else:
            time.sleep(1.0)  # what a node that is not subscribed would have published by now
        stats = fresh_stats(lambda s: s.get("backlog", 0) == 0)
        with d.lock:
            out["steps"].append({"step": name, "connected": connected, "stats": stats,
                                 "depth": d.depth[depth_before:], "points": d.points[points_before:]})  # fmt: skip

    try:
        out["steps"].append({"step": "start", "state": state(), "stats": fresh_stats(lambda s: True)})
        transition("configure bad", Transition.TRANSITION_CONFIGURE)
        out["steps"][-1]["stats"] = fresh_stats(lambda s: bool(s.get("configure_error")))
        out["steps"][-1]["diagnostic"] = fresh_diagnostic()
        set_param("checkpoint", plan["checkpoint"])
        transition("configure", Transition.TRANSITION_CONFIGURE)
        out["steps"][-1]["stats"] = fresh_stats(lambda s: bool(s.get("model")))
        set_param("window_ms", 20.0)
        set_param("publish_color", False)
        stream("inactive stream", subscribed=False)
        transition("activate", Transition.TRANSITION_ACTIVATE)
        stream("active stream", subscribed=True)
        d.subscribe_points()
        wait_until(lambda: d.points_sub.get_publisher_count() > 0)
        time.sleep(0.5)  # the node's side of the match, which its get_subscription_count() reads
        stream("points stream", subscribed=True)
        transition("deactivate", Transition.TRANSITION_DEACTIVATE)
        out["steps"][-1]["diagnostic"] = fresh_diagnostic()
        stream("deactivated stream", subscribed=False)
        transition("activate again", Transition.TRANSITION_ACTIVATE)
        stream("reactivated stream", subscribed=True)
        transition("deactivate again", Transition.TRANSITION_DEACTIVATE)
        transition("cleanup", Transition.TRANSITION_CLEANUP)
        out["steps"][-1]["stats"] = fresh_stats(lambda s: not s.get("model"))
        set_param("checkpoint", plan["other_checkpoint"])
        transition("configure other", Transition.TRANSITION_CONFIGURE)
        out["steps"][-1]["stats"] = fresh_stats(lambda s: bool(s.get("model")))
        transition("shutdown", Transition.TRANSITION_INACTIVE_SHUTDOWN)
    except Exception as err:  # recorded for the test's failure message
        out["error"] = f"{type(err).__name__}: {err}"
    finally:
        with open(argv[1], "wb") as fh:
            pickle.dump(out, fh)
        executor.shutdown(timeout_sec=2.0)
        spinner.join(timeout=5.0)
        d.destroy_node()
        rclpy.try_shutdown()
    return 0 if out["error"] is None else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

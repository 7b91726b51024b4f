"""Subscriber process for the playback tests (run as a script, not collected by pytest).

``python play_listener.py PLAN.json OUT.pkl``.  The plan names topics and their types,
the subscription reliability, whether to record ``/clock``, and when to stop: after
``count`` messages in all (or on ``count_topic``), ``seconds`` after the first one, or at ``timeout``.
Every message is recorded as (arrival time.monotonic(), topic, raw CDR bytes); ``/clock``
as (arrival, clock ns).  Prints ``listening`` once subscribed, ``matched TOPIC`` once a
subscription has matched a publisher (this side of the match), and with a ``ready`` plan
``{"topic": T, "key": K}`` prints ``ready`` once every subscription has matched and a JSON
message on T has ``K >= 1``: the publisher's side of the match, which this process cannot see.
Volatile samples published before both sides matched are lost, so the test starts the data
only after ``ready``.
"""

from __future__ import annotations

import importlib
import json
import pickle
import sys
import threading
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy


def _cls(msgtype: str):
    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _confirmed(messages: list, lock: threading.Lock, ready: dict) -> bool:
    """Whether the latest message on ``ready["topic"]`` (std_msgs/String JSON) has ``ready["key"] >= 1``."""
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String

    with lock:
        raw = next((m[2] for m in reversed(messages) if m[1] == ready["topic"]), None)
    return raw is not None and json.loads(deserialize_message(raw, String).data).get(ready["key"], 0) >= 1


def main(argv: list[str]) -> int:
    plan = json.loads(open(argv[0]).read())  # noqa: SIM115 - test-internal file
    rclpy.init()
    node = rclpy.create_node("play_listener")
    reliability = ReliabilityPolicy.RELIABLE if plan.get("reliable") else ReliabilityPolicy.BEST_EFFORT
    qos = QoSProfile(depth=1000, reliability=reliability)
    lock = threading.Lock()
    messages: list[tuple[float, str, bytes]] = []
    clock: list[tuple[float, int]] = []

    def on_message(topic: str):
        def callback(raw: bytes) -> None:
            with lock:
                messages.append((time.monotonic(), topic, raw))

        return callback

    subs = {
        topic: node.create_subscription(_cls(msgtype), topic, on_message(topic), qos, raw=True)
        for topic, msgtype in plan["topics"].items()
    }
    unmatched = set(subs)
    ready = plan.get("ready")
    if plan.get("clock"):
        from rosgraph_msgs.msg import Clock

        def on_clock(msg: Clock) -> None:
            with lock:
                clock.append((time.monotonic(), msg.clock.sec * 1_000_000_000 + msg.clock.nanosec))

        node.create_subscription(Clock, "/clock", on_clock, QoSProfile(depth=100, reliability=reliability))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    print("listening", flush=True)
    deadline = time.monotonic() + plan.get("timeout", 60.0)
    try:
        while time.monotonic() < deadline:
            for topic in sorted(t for t in unmatched if subs[t].get_publisher_count() > 0):
                unmatched.discard(topic)
                print(f"matched {topic}", flush=True)
            if ready is not None and not unmatched and _confirmed(messages, lock, ready):
                ready = None
                print("ready", flush=True)
            with lock:
                n, first = len(messages), messages[0][0] if messages else None
            if plan.get("count_topic"):
                with lock:
                    n = sum(1 for m in messages if m[1] == plan["count_topic"])
            if plan.get("count") and n >= plan["count"]:
                break
            if plan.get("seconds") and first is not None and time.monotonic() - first > plan["seconds"]:
                break
            time.sleep(0.01)
        time.sleep(plan.get("linger", 0.0))
    finally:
        with lock, open(argv[1], "wb") as fh:
            pickle.dump({"messages": messages, "clock": clock}, fh)
        executor.shutdown(timeout_sec=2.0)
        spinner.join(timeout=5.0)
        node.destroy_node()
        rclpy.try_shutdown()
    print(f"received {len(messages)} messages", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

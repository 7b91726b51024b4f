"""One end of the loopback wire test, run as its own process (``python wire_peer.py publish|receive MANIFEST``).

The manifest (JSON) lists ``{"type": "pkg/msg/Name", "topic": "/t", "payload": "file.cdr"}``
entries. ``publish`` waits until each topic has a matched subscriber, then sends each
payload twice: as the raw serialized bytes, and as the message object deserialized
from them. ``receive`` subscribes to every topic with ``raw=True``, prints ``READY``,
and writes the first two messages per topic to ``<payload>.received.<i>``.
Both exit 0 when done, 1 on timeout.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import time
from pathlib import Path

import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

#: reliable, deep enough that nothing is dropped: the test checks bytes, not QoS
QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
SENDS_PER_TOPIC = 2


def message_class(type_name: str) -> type:
    """``"dvs_msgs/msg/EventArray"`` -> the generated Python class."""
    package, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def publish(entries: list[dict[str, str]], timeout: float) -> int:
    node = rclpy.create_node("wire_peer_publisher")
    publishers = [(node.create_publisher(message_class(e["type"]), e["topic"], QOS), e) for e in entries]
    deadline = time.monotonic() + timeout
    while any(p.get_subscription_count() == 0 for p, _ in publishers):
        if time.monotonic() > deadline:
            print("TIMEOUT waiting for subscribers", flush=True)
            return 1
        time.sleep(0.05)
    for publisher, entry in publishers:
        raw = Path(entry["payload"]).read_bytes()
        publisher.publish(raw)  # bytes: rclpy publishes them as they are
        publisher.publish(deserialize_message(raw, message_class(entry["type"])))
    for publisher, _ in publishers:
        publisher.wait_for_all_acked(Duration(seconds=timeout))
    print("PUBLISHED", flush=True)
    return 0


def receive(entries: list[dict[str, str]], timeout: float) -> int:
    node = rclpy.create_node("wire_peer_receiver")
    received: dict[str, list[bytes]] = {e["topic"]: [] for e in entries}

    def keep(topic: str):  # one callback per topic
        return lambda raw: received[topic].append(raw)

    for e in entries:
        node.create_subscription(message_class(e["type"]), e["topic"], keep(e["topic"]), QOS, raw=True)
    print("READY", flush=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    deadline = time.monotonic() + timeout
    while any(len(v) < SENDS_PER_TOPIC for v in received.values()):
        if time.monotonic() > deadline:
            print(f"TIMEOUT received {[len(v) for v in received.values()]}", flush=True)
            return 1
        executor.spin_once(timeout_sec=0.1)
    for e in entries:
        for i, raw in enumerate(received[e["topic"]][:SENDS_PER_TOPIC]):
            Path(f"{e['payload']}.received.{i}").write_bytes(raw)
    print("RECEIVED", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("mode", choices=["publish", "receive"])
    parser.add_argument("manifest", type=Path)
    parser.add_argument("--timeout", type=float, default=20.0, help="seconds")
    args = parser.parse_args(argv)
    entries = json.loads(args.manifest.read_text())
    rclpy.init()
    return (publish if args.mode == "publish" else receive)(entries, args.timeout)


if __name__ == "__main__":
    # The peer has reported by now.  Tearing its participant down while the other peer tears down its own
    # hung in rmw_fastrtps once in CI (destroy during discovery), and this test is about the bytes, not
    # about shutdown: leave without rmw teardown.
    code = main()
    sys.stdout.flush()
    os._exit(code)

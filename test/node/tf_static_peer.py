"""Two latched /tf_static publishers, as a robot_state_publisher and a static_transform_publisher are.

``python tf_static_peer.py LINKS.json``: a JSON list of two lists of links, each link
``[parent, child, [x, y, z], [qx, qy, qz, qw]]``; each list goes out once, from its own node,
with tf2's static broadcaster QoS (reliable, transient local, depth 1), before any subscriber
exists.  Prints ``published`` and spins until SIGTERM / SIGINT.
"""

from __future__ import annotations

import json
import sys

import rclpy
from geometry_msgs.msg import Quaternion, Transform, TransformStamped, Vector3
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Header
from tf2_msgs.msg import TFMessage

STATIC = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _message(links: list) -> TFMessage:
    return TFMessage(
        transforms=[
            TransformStamped(
                header=Header(frame_id=parent),
                child_frame_id=child,
                transform=Transform(
                    translation=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                    rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
                ),
            )
            for parent, child, t, q in links
        ]
    )


def main(argv: list[str]) -> int:
    groups = json.loads(open(argv[0]).read())  # noqa: SIM115 - test-internal file
    rclpy.init()
    executor = SingleThreadedExecutor()
    nodes = []
    try:
        for k, links in enumerate(groups):
            node = rclpy.create_node(f"static_tf_peer_{k}")
            node.create_publisher(TFMessage, "/tf_static", STATIC).publish(_message(links))
            executor.add_node(node)
            nodes.append(node)
        print("published", flush=True)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

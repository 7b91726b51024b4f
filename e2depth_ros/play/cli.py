"""``e2depth play BAG``: publish a bag's messages on their topics with their recorded timing.

Without ``ros2 bag`` (not on PyPI), this drives the live ``depth_node`` from the bags that
``e2depth replay`` scores: ROS 2 mcap or sqlite3 bags, ROS 1 ``.bag`` files and mcap files
cut off by a killed recorder.  Messages go out as the bag's CDR bytes (events are never
re-serialised), on publishers of their own type (every type with a Python message package
here: events, camera_info, ground-truth depth, ...), with the QoS rosbag2 would choose
(the recorded offers, else best effort for sensor data).  ``--clock`` publishes
``/clock`` for nodes with ``use_sim_time:=true``.  Playback never skips messages to keep
up; at the end (or on Ctrl-C) it prints how far behind the requested rate it ran.
ROS arguments (remapping, ``__ns``) go after ``--ros-args``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from e2depth_ros.errors import E2DepthError
from e2depth_ros.play.qos import RELIABILITY_CHOICES

__all__ = ["build_parser", "main"]

log = logging.getLogger("e2depth.play")
NODE_NAME = "e2depth_play"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="e2depth play", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("bag", type=Path, help="rosbag2 directory, .mcap/.db3 file, or ROS 1 .bag")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    p.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    p.add_argument("--start", type=float, default=0.0, metavar="S", help="skip the first S seconds of the bag")
    p.add_argument("--duration", type=float, default=None, metavar="D", help="play only D seconds of the bag")
    p.add_argument("--topics", nargs="+", default=[], metavar="TOPIC", help="play only these topics (default all)")
    p.add_argument(
        "--clock",
        type=float,
        nargs="?",
        const=40.0,
        default=0.0,
        metavar="HZ",
        help="publish /clock (rosgraph_msgs/Clock) at HZ wall-clock rate (default 40 when given)",
    )
    p.add_argument(
        "--reliability",
        choices=RELIABILITY_CHOICES,
        default="auto",
        help="auto: recorded offers, else best effort for sensor data; or force one for every topic",
    )
    p.add_argument("--wait-for", nargs="+", default=[], metavar="TOPIC", help="start once these have a subscriber")
    p.add_argument("--wait-timeout", type=float, default=30.0, metavar="S", help="give up waiting after S s")
    p.add_argument(
        "--wait-settle",
        type=float,
        default=0.5,
        metavar="S",
        help="then wait S s more: the subscribers match us after we matched them (default 0.5)",
    )
    p.add_argument("--delay", type=float, default=0.0, metavar="S", help="sleep S s before the first message")
    p.add_argument("--report", type=Path, help="write the timing report as JSON here")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``e2depth play`` / ``ros2 run e2depth_ros play``."""
    import rclpy
    from rclpy.utilities import remove_ros_args

    args_all = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(remove_ros_args([NODE_NAME, *args_all])[1:])
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr)
    from e2depth_ros.play.player import Player, PlayOptions
    from e2depth_ros.play.source import PlaybackSource

    rclpy.init(args=[NODE_NAME, *args_all])
    node = None
    try:
        options = PlayOptions(
            rate=args.rate,
            loop=args.loop,
            clock_hz=args.clock,
            reliability=args.reliability,
            wait_for=tuple(args.wait_for),
            wait_timeout_s=args.wait_timeout,
            wait_settle_s=args.wait_settle,
            delay_s=args.delay,
        )
        with PlaybackSource(args.bag, topics=args.topics, start_s=args.start, duration_s=args.duration) as source:
            node = rclpy.create_node(NODE_NAME)
            player = Player(node, source, options)
            total = sum(source.topics[t].count for t in player.publishers)
            extras = (", looping" if args.loop else "") + (", /clock" if args.clock else "")
            print(f"playing {args.bag}: {len(player.publishers)} topics, {total} messages, rate {args.rate:g}{extras}")
            for name, note in player.qos_notes.items():
                print(f"  {name} ({source.topics[name].msgtype}): {note}")
            sys.stdout.flush()
            report = player.run()
            if source.decode_errors:
                print(f"skipped {source.decode_errors} messages that could not be converted", flush=True)
    except E2DepthError as err:
        print(f"e2depth play: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    print(report.summary(), flush=True)
    if args.report:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(report.as_dict(), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

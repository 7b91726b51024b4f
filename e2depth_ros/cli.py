"""``e2depth <subcommand>``: one dispatcher for every executable of the package.

The ament executables in ``lib/e2depth_ros/`` are entry points of this module
too (``depth_node = e2depth_ros.cli:depth_node``), so that ``ros2 run e2depth_ros
<exe>`` and ``e2depth <exe>`` run identical code, and a Ctrl-C while a command is
still importing torch and rclpy (seconds) ends it with one line and exit code 130
instead of a traceback.
"""

from __future__ import annotations

import importlib
import sys

__all__ = ["COMMANDS", "EXIT_INTERRUPTED", "main"]

#: exit code of a command interrupted by Ctrl-C before it could handle it (the shell's 128 + SIGINT)
EXIT_INTERRUPTED = 130

#: subcommand -> ("module:function", one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "depth_node": ("e2depth_ros.node.depth_node:main", "the real-time ROS 2 depth node"),
    "depth_lifecycle_node": ("e2depth_ros.node.depth_lifecycle_node:main", "depth_node as a managed lifecycle node"),
    "replay": ("e2depth_ros.replay.cli:main", "run a converted MVSEC mcap bag through the pipeline and score it"),
    "evaluate": (
        "e2depth_ros.evaluation.cli:main",
        "score a checkpoint on simulated datasets or bags, per lighting condition, against a constant",
    ),
    "train": ("e2depth_ros.train.cli:main", "train the network on simulated shards or bags"),
    "average": ("e2depth_ros.train.average:main", "average checkpoints' weights (SWA) into one checkpoint"),
    "widen": ("e2depth_ros.train.widen:main", "widen a trained checkpoint's channels, keeping its outputs"),
    "simulate": ("e2depth_ros.sim.cli:main", "generate a DENSE-like synthetic event dataset"),
    "predict": ("e2depth_ros.predict:main", "run a checkpoint on voxel grids or event windows"),
    "bench": ("e2depth_ros.bench.cli:main", "measure throughput against in-run baselines"),
    "play": ("e2depth_ros.play.cli:main", "publish a bag's messages with their recorded timing (no ros2 bag needed)"),
    "demo": ("e2depth_ros.demo:main", "the built-in end-to-end demo"),
}


def resolve(name: str):
    """Import a subcommand's ``main`` lazily so that ``--help`` stays fast."""
    target, _ = COMMANDS[name]
    module, func = target.split(":")
    return getattr(importlib.import_module(module), func)


def _usage() -> str:
    lines = ["usage: e2depth <subcommand> [args...]", "", "subcommands:"]
    width = max(map(len, COMMANDS))
    lines += [f"  {name:<{width}}  {help_}" for name, (_, help_) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Dispatch to a subcommand; ``e2depth --help`` lists them."""
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] in {"-h", "--help"}:
        print(_usage())
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"e2depth: unknown subcommand {name!r}\n{_usage()}", file=sys.stderr)
        return 2
    try:
        return int(resolve(name)(rest) or 0)
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def __getattr__(name: str):
    """``e2depth_ros.cli:<subcommand>``: the console-script entry point of one subcommand (PEP 562)."""
    if name in COMMANDS:
        return lambda: main([name, *sys.argv[1:]])
    msg = f"module {__name__!r} has no attribute {name!r}"
    raise AttributeError(msg)


if __name__ == "__main__":
    sys.exit(main())

"""``depth_node``: live event stream -> metric depth images, continuously.

The plain (unmanaged) node: it configures and activates itself at construction.
Its behaviour is :class:`~e2depth_ros.node.depth_core.DepthCore`, shared with the
managed ``depth_lifecycle_node``.  See ``docs/node.md`` for topics, QoS, timing
semantics and the backlog policy.

Exit codes: 0 on Ctrl-C / SIGTERM / shutdown, 2 on a bad parameter or checkpoint
(one line on stderr naming it), 130 on a Ctrl-C while the executable still imports
its modules (see :mod:`e2depth_ros.cli`).
"""

from __future__ import annotations

import functools
import sys
from typing import TYPE_CHECKING

from rclpy.node import Node

from e2depth_ros.node.depth_core import NODE_NAME, DepthCore, run_node

if TYPE_CHECKING:
    from rclpy.context import Context

__all__ = ["NODE_NAME", "DepthNode", "main"]


class DepthNode(DepthCore, Node):
    """Subscribes to raw event messages and publishes ``~/depth`` (32FC1 m), see module docstring."""

    def __init__(self, *, context: Context | None = None, close_on_error: bool = True) -> None:
        """``close_on_error`` False leaves a failed node to the caller: the executable reports the error
        before any teardown (destroying a just-created node can crash in the middleware, see ``run_node``)."""
        super().__init__(NODE_NAME, context=context)
        try:
            self._init_core(read_only=True)
            self._configure_core()
            self._activate_core()
        except BaseException:
            if close_on_error:
                self.close()
            raise


def main(argv: list[str] | None = None) -> int:
    """``depth_node [--ros-args ...]``; returns the exit code."""
    return run_node(
        functools.partial(DepthNode, close_on_error=False),
        argv,
        prog=NODE_NAME,
        description="E2Depth: event stream -> ~/depth (sensor_msgs/Image 32FC1, metres, NaN invalid).",
    )


if __name__ == "__main__":
    sys.exit(main())

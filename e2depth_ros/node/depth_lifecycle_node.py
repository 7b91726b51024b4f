"""``depth_lifecycle_node``: the managed (lifecycle) variant of ``depth_node``.

Same parameters, topics and behaviour, one implementation (:class:`DepthCore`); a
system manager (nav2's lifecycle manager, ``launch/depth.launch.py lifecycle:=true``,
or any ``lifecycle_msgs/srv/ChangeState`` client) drives it:

- ``configure``: validate the parameters, load the checkpoint, warm up the model and the
  decoders, create the outputs.  A bad checkpoint or parameter fails the transition
  (FAILURE): the node stays ``unconfigured``, the reason is logged and published in
  ``~/stats`` (``configure_error``) and ``/diagnostics`` (ERROR).  Parameters may be set
  while ``unconfigured`` only, so a failed or cleaned-up node can be configured again
  with another checkpoint;
- ``activate``: subscribe to the events and publish;
- ``deactivate``: unsubscribe, finish the queued windows; the model stays loaded and the
  next activation starts a fresh recurrent state;
- ``cleanup`` / ``shutdown``: release the model, the inference thread and every output.

``~/stats`` and ``/diagnostics`` are published in every state with the lifecycle state.
Exit codes as ``depth_node``: 2 only for a parameter override of the wrong type or
range at startup (rclpy rejects those at declaration), 130 for a Ctrl-C during its imports; 0 otherwise.
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING

from rcl_interfaces.msg import SetParametersResult
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from e2depth_ros.errors import E2DepthError
from e2depth_ros.node.depth_core import FINALIZED, NODE_NAME, DepthCore, run_node
from e2depth_ros.node.parameters import runtime_change_error

if TYPE_CHECKING:
    from rclpy.context import Context
    from rclpy.parameter import Parameter

__all__ = ["EXECUTABLE", "DepthLifecycleNode", "main"]

#: the executable's name; the node keeps the name ``depth_node``, so params files and topics are shared
EXECUTABLE = "depth_lifecycle_node"


class DepthLifecycleNode(DepthCore, LifecycleNode):
    """``depth_node`` as a managed node (see module docstring); starts ``unconfigured``."""

    def __init__(self, *, context: Context | None = None) -> None:
        super().__init__(NODE_NAME, context=context)
        try:
            self._init_core(read_only=False)
        except BaseException:
            self.close()
            raise
        self.add_on_set_parameters_callback(self._check_parameter_change)

    def _check_parameter_change(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            reason = runtime_change_error(p.name, configured=self._cfg is not None)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    # ---- transitions ---------------------------------------------------------------------

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._configure_core()
        except E2DepthError as err:
            self._configure_error = str(err)
            self.get_logger().error(f"configure failed, staying unconfigured: {err}")
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info(f"configured: {self._model.file or 'random weights'} ({self._model.precision})")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._activate_core()
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._deactivate_core()
        self.get_logger().info("deactivated: events unsubscribed, the model stays loaded")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._cleanup_core()
        self.get_logger().info("cleaned up: model and outputs released")
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._cleanup_core()
        self._lifecycle_state = FINALIZED
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """An unexpected exception in a transition: release everything and go back to ``unconfigured``."""
        self.get_logger().error(f"error while leaving {state.label}: releasing everything")
        self._cleanup_core()
        return TransitionCallbackReturn.SUCCESS


def main(argv: list[str] | None = None) -> int:
    """``depth_lifecycle_node [--ros-args ...]``; returns the exit code."""
    return run_node(
        DepthLifecycleNode,
        argv,
        prog=EXECUTABLE,
        description="E2Depth as a managed node (configure, activate, deactivate, cleanup): "
        "event stream -> ~/depth (sensor_msgs/Image 32FC1, metres, NaN invalid).",
    )


if __name__ == "__main__":
    sys.exit(main())

"""``depth_node``: live event stream -> metric depth images, continuously.

Threads: the executor thread runs the subscription callback, which only decodes
and cuts windows (:meth:`DepthPipeline.ingest`) and hands them to the
:class:`InferenceWorker`; inference and publishing run on the worker thread, so
callbacks never block on the network.  See ``docs/node.md`` for topics, QoS,
timing semantics and the backlog policy.

Exit codes: 0 on Ctrl-C / SIGTERM / shutdown, 2 on a bad parameter or checkpoint
(one line on stderr naming it).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.event_handler import QoSRequestedIncompatibleQoSInfo, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSPolicyKind
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String
from std_srvs.srv import Trigger

from e2depth_ros.camera import CameraSetup, focal_from_camera_matrix
from e2depth_ros.errors import CheckpointError, ConfigError, DecodeError, E2DepthError
from e2depth_ros.model.precision import AUTO, resolve_precision
from e2depth_ros.model.shipped import shipped_checkpoint
from e2depth_ros.node.camera_info import camera_info_for, load_camera_info
from e2depth_ros.node.image_conversion import colorize_log_depth, depth_image, header, mask_invalid, rgb_image
from e2depth_ros.node.inference_worker import InferenceWorker
from e2depth_ros.node.parameters import DVS_EVENT_ARRAY, EVENT_PACKET, PARAMETERS, NodeConfig, read_config
from e2depth_ros.node.qos import events_qos, output_qos
from e2depth_ros.node.stats import Timings, diagnostic_status, log_line, stats_dict, stats_json
from e2depth_ros.pipeline import DepthPipeline
from e2depth_ros.types import Window

if TYPE_CHECKING:
    from rclpy.context import Context
    from rclpy.impl.rcutils_logger import RcutilsLogger

    from e2depth_ros.model import DepthEstimator

__all__ = ["NODE_NAME", "DepthNode", "main"]

NODE_NAME = "depth_node"
EXIT_BAD_CONFIG = 2
_MESSAGE_CLASSES = {
    DVS_EVENT_ARRAY: ("dvs_msgs.msg", "EventArray"),
    EVENT_PACKET: ("event_camera_msgs.msg", "EventPacket"),
}
_AUTO_DETECT_PERIOD_S = 0.25


def _message_class(type_name: str) -> type:
    module, cls = _MESSAGE_CLASSES[type_name]
    try:
        return getattr(importlib.import_module(module), cls)
    except ImportError as err:
        package = module.split(".")[0]
        msg = f"events_type {type_name!r} needs the ROS interface package {package!r}, which is not installed"
        raise ConfigError(msg) from err


def load_estimator(cfg: NodeConfig, logger: RcutilsLogger) -> DepthEstimator:
    """Build the estimator from ``checkpoint`` (or the shipped model, or random weights if allowed)."""
    import torch

    from e2depth_ros.depth_encoding import DepthEncoding
    from e2depth_ros.model import DepthEstimator, E2DepthNet, ModelConfig, load_checkpoint

    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)
    encoding = DepthEncoding(cfg.max_depth, cfg.alpha)
    path = Path(cfg.checkpoint).expanduser() if cfg.checkpoint else shipped_checkpoint()
    if path is None:
        if not cfg.allow_random_weights:
            msg = (
                "no checkpoint given and no shipped model in models/: "
                "pass checkpoint:=PATH (or allow_random_weights:=true for a demo)"
            )
            raise CheckpointError(msg)
        logger.warning("allow_random_weights: running RANDOM weights, the depth is meaningless (demo only)")
        torch.manual_seed(0)
        model = E2DepthNet(ModelConfig(num_bins=cfg.num_bins)).eval()
    else:
        loaded = load_checkpoint(path)
        if (loaded.encoding.max_depth, loaded.encoding.alpha) != (encoding.max_depth, encoding.alpha):
            logger.warning(
                f"checkpoint {path} was trained with max_depth={loaded.encoding.max_depth}, "
                f"alpha={loaded.encoding.alpha}; using the parameters max_depth={encoding.max_depth}, "
                f"alpha={encoding.alpha}"
            )
        model = loaded.model
        logger.info(f"checkpoint {path} (weights sha256 {loaded.sha256[:12]})")
        if not cfg.checkpoint:
            card = path.with_suffix(".md")
            logger.warning(
                f"no checkpoint parameter: using the shipped model {path.name}, a smoke-test model trained on "
                f"synthetic data only (see {card.name if card.exists() else 'models/README.md'}); "
                "pass checkpoint:=PATH for real use"
            )
    if model.num_bins != cfg.num_bins:
        msg = f"parameter num_bins = {cfg.num_bins} does not match the checkpoint's {model.num_bins} input bins"
        raise ConfigError(msg)
    precision = resolve_precision(cfg.precision, cfg.device)
    if cfg.precision == AUTO:
        logger.info(f"precision auto: running {precision} on {cfg.device}")
    camera = loaded.camera if path is not None else None
    return DepthEstimator(model, device=cfg.device, precision=precision, encoding=encoding, camera=camera)


def camera_setup(cfg: NodeConfig, estimator: DepthEstimator, info: CameraInfo | None, source: str) -> CameraSetup:
    """The canonical-camera settings: ``focal_px`` first, then the CameraInfo, else no input focal."""
    return CameraSetup.resolve(
        mode=cfg.canonical_camera,
        model=estimator.camera,
        canonical_focal_px=cfg.canonical_focal_px,
        focal_px=cfg.focal_px,
        focal_source="focal_px parameter",
        camera_focal_px=focal_from_camera_matrix(info.k) if info is not None else None,
        camera_source=source,
        splat=cfg.splat,
    )


class DepthNode(Node):
    """Subscribes to raw event messages and publishes ``~/depth`` (32FC1 m), see module docstring."""

    def __init__(self, *, context: Context | None = None) -> None:
        super().__init__(NODE_NAME, context=context)
        try:
            self._setup()
        except BaseException:
            self.close()
            raise

    # ---- setup -------------------------------------------------------------------------

    def _setup(self) -> None:
        self._closing = False
        self._worker = None
        self._pipeline = None
        self._events_sub = None
        self._events_type = ""
        self._cfg = cfg = read_config(self)
        self._depth_range = cfg.valid_range_m
        self._publish_color = cfg.publish_color
        self._camera_info: CameraInfo | None = load_camera_info(cfg.camera_info_file) if cfg.camera_info_file else None
        if cfg.events_type != "auto":
            _message_class(cfg.events_type)  # fail at startup when the interface package is missing
        self._estimator = load_estimator(cfg, self.get_logger())
        self._camera_setup = camera_setup(cfg, self._estimator, self._camera_info, "camera_info_file")
        self.get_logger().info(self._camera_setup.status())
        if cfg.width and cfg.height:
            cam = self._camera_setup.for_sensor(cfg.width, cfg.height)
            size = (cam.network_height, cam.network_width) if cam else (cfg.height, cfg.width)
            self._estimator.warmup(*size)

        qos = output_qos()
        self._depth_pub = self.create_publisher(Image, "~/depth", qos)
        self._color_pub = self.create_publisher(Image, "~/depth_color", qos)
        self._info_pub = None
        if cfg.camera_info_topic or cfg.camera_info_file:
            self._info_pub = self.create_publisher(CameraInfo, "~/camera_info", qos)
        if cfg.camera_info_topic:
            self.create_subscription(CameraInfo, cfg.camera_info_topic, self._on_camera_info, events_qos(depth=1))
        self._stats_pub = self.create_publisher(String, "~/stats", qos)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", qos)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.add_post_set_parameters_callback(self._after_set_parameters)

        self._timings = Timings()
        self._published = 0
        self._internal_errors = 0
        self._last_stamp_ns: int | None = None
        self._started = time.monotonic()
        self._prev_stats: dict | None = None
        self._worker = InferenceWorker(
            self._process,
            max_backlog=cfg.max_backlog_windows,
            policy=cfg.backlog_policy,
            on_drop=self._on_drop,
            on_error=self._on_worker_error,
        )
        self._worker.start()
        self.create_timer(cfg.stats_period_s, self._on_stats_timer)
        self._topic = self.resolve_topic_name(cfg.events_topic)
        if cfg.events_type == "auto":
            self.get_logger().info(f"waiting for a publisher on {self._topic} to detect its message type")
            self._detect_timer = self.create_timer(_AUTO_DETECT_PERIOD_S, self._detect_events_type)
        else:
            self._subscribe(cfg.events_type)

    def _subscribe(self, type_name: str) -> None:
        cfg = self._cfg
        self._pipeline = DepthPipeline(
            self._estimator,
            events_type=type_name,
            window_ns=cfg.window_ns,
            max_gap_ns=cfg.max_gap_ns,
            num_bins=cfg.num_bins,
            width=cfg.width,
            height=cfg.height,
            event_mask=cfg.mask_no_events,
            camera=self._camera_setup,
        )
        self._events_type = type_name
        qos = events_qos(cfg.reliability, cfg.qos_depth)
        msg_class = _message_class(type_name)
        callbacks = SubscriptionEventCallbacks(incompatible_qos=self._on_incompatible_qos)
        self._events_sub = self.create_subscription(
            msg_class, self._topic, self._on_events, qos, event_callbacks=callbacks, raw=True
        )
        self.get_logger().info(
            f"subscribed to {self._topic} ({type_name}, {cfg.reliability}, depth {cfg.qos_depth}); "
            f"{cfg.window_ms:g} ms windows, {cfg.num_bins} bins, publishing {self.resolve_topic_name('~/depth')}"
        )

    def _detect_events_type(self) -> None:
        types = dict(self.get_topic_names_and_types()).get(self._topic, [])
        if not types:
            return
        usable = [t for t in types if t in _MESSAGE_CLASSES]
        if not usable:
            self.get_logger().error(
                f"{self._topic} has type {types}, not one of {sorted(_MESSAGE_CLASSES)}", throttle_duration_sec=10.0
            )
            return
        self._detect_timer.cancel()
        self.destroy_timer(self._detect_timer)
        self._subscribe(usable[0])  # a ConfigError (interface package missing) ends spin: exit code 2

    # ---- callbacks (executor thread) ---------------------------------------------------

    def _on_events(self, raw: bytes) -> None:
        received_ns = time.monotonic_ns()
        try:
            windows = self._pipeline.ingest(raw)
        except DecodeError as err:
            self.get_logger().warning(f"dropped a malformed event message: {err}", throttle_duration_sec=1.0)
            return
        except Exception as err:  # a decoder bug must not kill a node that runs for hours
            self._internal_errors += 1
            self.get_logger().error(f"event callback failed ({type(err).__name__}: {err})", throttle_duration_sec=1.0)
            logging.getLogger(__name__).debug("event callback failure", exc_info=True)
            return
        for window in windows:
            self._worker.submit((window, received_ns))
        self._timings.add("callback", (time.monotonic_ns() - received_ns) / 1e6)

    def _on_drop(self, item: tuple[Window, int]) -> None:
        self._pipeline.drop(item[0])
        dropped = self._pipeline.counters().windows_dropped
        self.get_logger().warning(
            f"inference is behind real time: {dropped} windows dropped so far "
            f"({self._cfg.backlog_policy}, max_backlog_windows={self._cfg.max_backlog_windows})",
            throttle_duration_sec=1.0,
        )

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self._pipeline is None:
            response.success, response.message = False, "no event stream yet"
            return response
        self._pipeline.request_reset("~/reset service")
        self.get_logger().info("~/reset: the recurrent state is reset before the next window")
        response.success, response.message = True, "state reset before the next window"
        return response

    def _on_incompatible_qos(self, event: QoSRequestedIncompatibleQoSInfo) -> None:
        policy = QoSPolicyKind(event.last_policy_kind).name
        self.get_logger().warning(
            f"a publisher on {self._topic} offers QoS incompatible with ours ({policy}): no events arrive from it; "
            f"drivers publish best-effort, so try reliability:=best_effort",
            throttle_duration_sec=5.0,
        )

    def _on_camera_info(self, msg: CameraInfo) -> None:
        self._camera_info = msg
        if self._cfg.focal_px:
            return  # the parameter wins over the topic
        try:
            setup = camera_setup(self._cfg, self._estimator, msg, f"camera_info {self._cfg.camera_info_topic}")
        except ConfigError as err:
            self.get_logger().warning(f"ignoring a camera_info: {err}", throttle_duration_sec=10.0)
            return
        if setup == self._camera_setup:
            return
        self._camera_setup = setup
        self.get_logger().info(setup.status())
        if self._pipeline is not None:
            self._pipeline.set_input_focal(setup.input_focal_px, setup.input_source)

    def _after_set_parameters(self, params: list[Parameter]) -> None:
        """Apply accepted changes (rclpy has checked type and read-only before)."""
        for p in params:
            if p.name == "publish_color":
                self._publish_color = bool(p.value)

    def _on_stats_timer(self) -> None:
        stats = self.stats()
        self._stats_pub.publish(String(data=stats_json(stats)))
        frame = self._cfg.frame_id or self._topic
        array = DiagnosticArray(
            header=header(self.get_clock().now().nanoseconds, frame),
            status=[diagnostic_status(stats, self._prev_stats, name=f"{self.get_name()}: depth", hardware_id=frame)],
        )
        self._diag_pub.publish(array)
        if self._pipeline is not None:
            self.get_logger().info(log_line(stats, self._prev_stats, self._cfg.stats_period_s))
        self._prev_stats = stats

    # ---- inference thread --------------------------------------------------------------

    def _process(self, item: tuple[Window, int]) -> None:
        window, received_ns = item
        start = time.perf_counter()
        frame = self._pipeline.infer(window)
        infer_ms = (time.perf_counter() - start) * 1e3
        hdr = header(frame.stamp_ns, self._cfg.frame_id or frame.frame_id)
        no_events = ~frame.extras["event_mask"] if self._cfg.mask_no_events else None
        depth = mask_invalid(frame.depth_m, *self._depth_range, no_events)
        self._depth_pub.publish(depth_image(depth, hdr))
        if self._info_pub is not None and self._camera_info is not None:
            info = self._camera_info
            if (info.height, info.width) != depth.shape:
                self.get_logger().warning(
                    f"camera_info is {info.width}x{info.height} but the depth image is "
                    f"{depth.shape[1]}x{depth.shape[0]}: check the calibration",
                    throttle_duration_sec=10.0,
                )
            self._info_pub.publish(camera_info_for(info, hdr))
        if self._publish_color and self._color_pub.get_subscription_count() > 0:
            rgb = colorize_log_depth(frame.log_depth, valid=np.isfinite(depth))
            self._color_pub.publish(rgb_image(rgb, hdr))
        self._published += 1
        self._last_stamp_ns = frame.stamp_ns
        self._timings.add("latency", (time.monotonic_ns() - received_ns) / 1e6)
        self._timings.add("infer", infer_ms)

    def _on_worker_error(self, item: tuple[Window, int], err: BaseException) -> None:
        if self._closing or not rclpy.ok(context=self.context):
            return
        self.get_logger().error(
            f"inference failed on window at t={item[0].t_start_ns} ns ({type(err).__name__}: {err})",
            throttle_duration_sec=1.0,
        )

    # ---- public ------------------------------------------------------------------------

    def stats(self) -> dict:
        """The dict published on ``~/stats`` (see :func:`e2depth_ros.node.stats.stats_dict`)."""
        return stats_dict(
            self._pipeline.counters() if self._pipeline is not None else None,
            self._worker.counters(),
            published=self._published,
            internal_errors=self._internal_errors,
            timings=self._timings.summary(),
            events_type=self._events_type,
            last_stamp_ns=self._last_stamp_ns,
            uptime_s=time.monotonic() - self._started,
            camera=self._pipeline.camera_description() if self._pipeline is not None else self._camera_setup.describe(),
        )

    def close(self) -> None:
        """Stop the inference thread and destroy the node (idempotent)."""
        if getattr(self, "_closed", False):
            return
        self._closed = self._closing = True
        worker = getattr(self, "_worker", None)
        if worker is not None:
            worker.stop()
        self.destroy_node()


def _help_epilog() -> str:
    rows = [f"  {s.name:<22} {s.default!r:<22} {s.description}" for s in PARAMETERS]
    return "ROS parameters (--ros-args -p name:=value, or --params-file FILE):\n" + "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    """``depth_node [--ros-args ...]``; returns the exit code."""
    args = sys.argv[1:] if argv is None else list(argv)
    from rclpy.utilities import remove_ros_args

    parser = argparse.ArgumentParser(
        prog=NODE_NAME,
        description="E2Depth: event stream -> ~/depth (sensor_msgs/Image 32FC1, metres, NaN invalid).",
        epilog=_help_epilog(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.parse_args(remove_ros_args([NODE_NAME, *args])[1:])
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] [%(name)s]: %(message)s", stream=sys.stderr)

    rclpy.init(args=[NODE_NAME, *args])
    node = None
    try:
        node = DepthNode()
        rclpy.spin(node)
    except E2DepthError as err:
        print(f"{NODE_NAME}: error: {err}", file=sys.stderr)
        return EXIT_BAD_CONFIG
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.close()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())

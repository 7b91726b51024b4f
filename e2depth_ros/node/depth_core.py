"""The depth node's behaviour, shared by the plain ``depth_node`` and the managed ``depth_lifecycle_node``.

:class:`DepthCore` is a mixin for an rclpy ``Node`` or ``LifecycleNode`` (the pattern of
rclpy's own ``LifecycleNodeMixin``), split along the lifecycle of a managed node:

- ``_init_core``: declare the parameters, ``~/stats`` and ``/diagnostics`` (published in every state);
- ``_configure_core``: validate the parameters, load and warm up the model and the decoders,
  create the outputs, the ``~/reset`` service and the inference thread;
- ``_activate_core``: subscribe to the events (or wait to detect their type);
- ``_deactivate_core``: unsubscribe and let the backlog drain; the model stays loaded;
- ``_cleanup_core``: release everything ``configure`` made.

The plain node runs the first three in its constructor.  Threads: the executor thread runs
the subscription callback, which only decodes and cuts windows (:meth:`DepthPipeline.ingest`)
and hands them to the :class:`InferenceWorker`; inference and publishing run on the worker
thread, so callbacks never block on the network.  See ``docs/node.md``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import QoSRequestedIncompatibleQoSInfo, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.parameter import Parameter
from rclpy.qos import QoSPolicyKind
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from e2depth_ros.camera import CameraSetup, focal_from_camera_matrix, principal_row_from_camera_matrix
from e2depth_ros.camera_mounting import REFUSED, TfMounting
from e2depth_ros.errors import ConfigError, DecodeError, E2DepthError
from e2depth_ros.node.camera_info import camera_info_for, load_camera_info
from e2depth_ros.node.image_conversion import colorize_log_depth, depth_image, header, mask_invalid, rgb_image
from e2depth_ros.node.inference_worker import InferenceWorker, WorkerCounters
from e2depth_ros.node.model_loading import load_model
from e2depth_ros.node.parameters import (
    DVS_EVENT_ARRAY,
    EVENT_PACKET,
    PARAMETERS,
    NodeConfig,
    declare_parameters,
    read_config,
    read_value,
)
from e2depth_ros.node.point_cloud import Intrinsics, Unprojector, event_counts, point_cloud2
from e2depth_ros.node.qos import events_qos, output_qos
from e2depth_ros.node.stats import Timings, diagnostic_status, log_line, stats_dict, stats_json
from e2depth_ros.node.tf_mounting import TF_MESSAGE, TF_STATIC_TOPIC, tf_static_qos
from e2depth_ros.pipeline import DepthPipeline
from e2depth_ros.types import Window

if TYPE_CHECKING:
    from rclpy.node import Node
    from tf2_msgs.msg import TFMessage

    from e2depth_ros.model import DepthEstimator
    from e2depth_ros.node.model_loading import ModelIdentity

__all__ = ["NODE_NAME", "DepthCore", "camera_setup", "message_class", "run_node"]

NODE_NAME = "depth_node"
EXIT_BAD_CONFIG = 2
_DECODED_TYPES = (DVS_EVENT_ARRAY, EVENT_PACKET)  #: the events types the node decodes
_AUTO_DETECT_PERIOD_S = 0.25
#: how long deactivate / cleanup wait for the windows already queued for inference
_DRAIN_TIMEOUT_S = 10.0

#: lifecycle state labels (lifecycle_msgs/msg/State); the plain node is always "active"
UNCONFIGURED, INACTIVE, ACTIVE, FINALIZED = "unconfigured", "inactive", "active", "finalized"


def message_class(type_name: str, needed_by: str = "") -> type:
    """The rclpy message class of ``pkg/msg/Name``; ConfigError naming the missing interface package
    and what needs it (``needed_by``; default: the events_type)."""
    package, _, name = type_name.split("/")
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except ImportError as err:
        who = needed_by or f"events_type {type_name!r}"
        msg = f"{who} needs the ROS interface package {package!r}, which is not installed"
        raise ConfigError(msg) from err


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


class DepthCore:
    """Raw event messages in, ``~/depth`` (32FC1 m) and friends out; mixed into an rclpy node (see module)."""

    # ---- construction ------------------------------------------------------------------

    def _init_core(self: Node, *, read_only: bool) -> None:
        self._closed = self._closing = False
        self._lifecycle_state = UNCONFIGURED
        self._configure_error = ""
        self._cfg: NodeConfig | None = None
        self._estimator: DepthEstimator | None = None
        self._model: ModelIdentity | None = None
        self._camera_setup: CameraSetup | None = None
        self._camera_info: CameraInfo | None = None
        self._worker: InferenceWorker | None = None
        self._pipeline: DepthPipeline | None = None
        self._events_sub = None
        self._detect_timer = None
        self._events_type = ""
        self._configured_entities: list = []
        self._points_pub = None
        self._unprojector = Unprojector()
        self._points_buffer = None
        self._tf_mounting: TfMounting | None = None
        self._started = time.monotonic()
        self._reset_counters()
        declare_parameters(self, read_only=None if read_only else False)
        qos = output_qos()
        self._stats_pub = self.create_publisher(String, "~/stats", qos)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", qos)
        self._stats_period_s = float(read_value(self, "stats_period_s"))
        self._stats_timer = self._wall_timer(self._stats_period_s, self._on_stats_timer)
        self.add_post_set_parameters_callback(self._after_set_parameters)

    def _wall_timer(self: Node, period_s: float, callback: Callable[[], None]):
        """A timer on the steady clock: health and type detection keep going under ``use_sim_time``
        while a bag is paused or before the first /clock."""
        return self.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _reset_counters(self) -> None:
        self._timings = Timings()
        self._published = 0
        self._points_published = 0
        self._points_skipped = 0
        self._internal_errors = 0
        self._last_stamp_ns: int | None = None
        self._prev_stats: dict | None = None

    # ---- lifecycle steps ---------------------------------------------------------------

    def _configure_core(self: Node) -> None:
        """Validate, load, warm up, then create the outputs; on any error nothing is kept (E2DepthError)."""
        cfg = read_config(self)
        info = load_camera_info(cfg.camera_info_file) if cfg.camera_info_file else None
        if info is not None and cfg.ground_enabled:
            principal_row_from_camera_matrix(info.k, info.height)  # a bad cy fails here, not at every window
        if cfg.events_type != "auto":
            message_class(cfg.events_type)  # fail now when the interface package is missing
        tf_message = message_class(TF_MESSAGE, "ground_frame") if cfg.ground_frame else None
        estimator, identity = load_model(cfg, self.get_logger())
        setup = camera_setup(cfg, estimator, info, "camera_info_file")
        self.get_logger().info(setup.status())
        if cfg.width and cfg.height:
            cam = setup.for_sensor(cfg.width, cfg.height)
            estimator.warmup(*((cam.network_height, cam.network_width) if cam else (cfg.height, cfg.width)))
        if cfg.events_type != "auto":  # auto: the detected type's decoders compile once it is known
            import msg_adapters

            msg_adapters.warmup((cfg.events_type,))

        self._cfg, self._estimator, self._model, self._camera_setup, self._camera_info = (
            cfg, estimator, identity, setup, info
        )  # fmt: skip
        self._configure_error = ""
        self._depth_range = cfg.valid_range_m
        self._publish_color = cfg.publish_color
        self._reset_counters()
        qos = output_qos()
        made = self._configured_entities
        self._depth_pub = self.create_publisher(Image, "~/depth", qos)
        self._color_pub = self.create_publisher(Image, "~/depth_color", qos)
        made += [self._depth_pub, self._color_pub]
        self._info_pub = None
        if cfg.camera_info_topic or cfg.camera_info_file:
            self._info_pub = self.create_publisher(CameraInfo, "~/camera_info", qos)
            made.append(self._info_pub)
            if cfg.publish_points:
                self._points_pub = self.create_publisher(PointCloud2, "~/points", qos)
                made.append(self._points_pub)
        elif cfg.publish_points:
            self.get_logger().info("~/points is off: it needs camera_info_file or camera_info_topic for the intrinsics")
        if cfg.camera_info_topic:
            made.append(
                self.create_subscription(CameraInfo, cfg.camera_info_topic, self._on_camera_info, events_qos(depth=1))
            )
        made.append(self.create_service(Trigger, "~/reset", self._on_reset))
        self._tf_mounting = None
        if tf_message is not None:
            self._tf_mounting = TfMounting(cfg.ground_frame, cfg.frame_id, monotone_columns=cfg.ground_monotone_columns)
            made.append(self.create_subscription(tf_message, TF_STATIC_TOPIC, self._on_tf_static, tf_static_qos()))
            self.get_logger().info(
                f"ground scale: its mounting comes from {self.resolve_topic_name(TF_STATIC_TOPIC)}, "
                f"{cfg.ground_frame} -> {cfg.frame_id or 'the events frame_id'}; off until they connect"
            )
        if cfg.stats_period_s != self._stats_period_s:
            self.destroy_timer(self._stats_timer)
            self._stats_period_s = cfg.stats_period_s
            self._stats_timer = self._wall_timer(cfg.stats_period_s, self._on_stats_timer)
        self._topic = self.resolve_topic_name(cfg.events_topic)
        self._worker = InferenceWorker(
            self._process,
            max_backlog=cfg.max_backlog_windows,
            policy=cfg.backlog_policy,
            on_drop=self._on_drop,
            on_error=self._on_worker_error,
        )
        self._worker.start()
        self._lifecycle_state = INACTIVE

    def _activate_core(self: Node) -> None:
        """Subscribe (the stream continues where a deactivate left it, with a fresh recurrent state)."""
        cfg = self._cfg
        if self._events_type:
            self._subscribe(self._events_type)
        elif cfg.events_type != "auto":
            self._subscribe(cfg.events_type)
        else:
            self.get_logger().info(f"waiting for a publisher on {self._topic} to detect its message type")
            self._detect_timer = self._wall_timer(_AUTO_DETECT_PERIOD_S, self._detect_events_type)
        self._lifecycle_state = ACTIVE

    def _deactivate_core(self: Node) -> None:
        """Stop taking events; finish the queued windows; the next activation starts a fresh state."""
        if self._detect_timer is not None:
            self.destroy_timer(self._detect_timer)
            self._detect_timer = None
        if self._events_sub is not None:
            self.destroy_subscription(self._events_sub)
            self._events_sub = None
        if self._worker is not None and not self._worker.wait_idle(_DRAIN_TIMEOUT_S):
            self.get_logger().warning(f"inference still busy {_DRAIN_TIMEOUT_S:g} s after deactivate")
        if self._pipeline is not None:
            self._pipeline.request_reset("deactivated")
        self._lifecycle_state = INACTIVE

    def _cleanup_core(self: Node) -> None:
        """Release the model, the thread and every entity ``configure`` made (idempotent)."""
        self._deactivate_core()
        if self._worker is not None:
            self._worker.stop()
            self._worker = None
        for entity in self._configured_entities:
            _destroy(self, entity)
        self._configured_entities = []
        self._points_pub = self._info_pub = None
        self._tf_mounting = None
        device = self._cfg.device if self._cfg is not None else "cpu"
        self._pipeline = self._estimator = self._model = self._camera_setup = self._cfg = None
        self._events_type = ""
        if device.startswith("cuda"):
            import torch

            torch.cuda.empty_cache()
        self._lifecycle_state = UNCONFIGURED

    # ---- events ------------------------------------------------------------------------

    def _subscribe(self: Node, type_name: str) -> None:
        cfg = self._cfg
        if self._pipeline is None:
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
                hold=cfg.hold,
                ground=cfg.ground if self._tf_mounting is None else self._tf_mounting.config,
            )
            self._events_type = type_name
            self._pass_principal_row("camera_info")
        qos = events_qos(cfg.reliability, cfg.qos_depth)
        callbacks = SubscriptionEventCallbacks(incompatible_qos=self._on_incompatible_qos)
        self._events_sub = self.create_subscription(
            message_class(type_name), self._topic, self._on_events, qos, event_callbacks=callbacks, raw=True
        )
        self.get_logger().info(
            f"subscribed to {self._topic} ({type_name}, {cfg.reliability}, depth {cfg.qos_depth}); "
            f"{cfg.window_ms:g} ms windows, {cfg.num_bins} bins, publishing {self.resolve_topic_name('~/depth')}"
        )

    def _detect_events_type(self: Node) -> None:
        types = dict(self.get_topic_names_and_types()).get(self._topic, [])
        if not types:
            return
        usable = [t for t in types if t in _DECODED_TYPES]
        if not usable:
            self.get_logger().error(
                f"{self._topic} has type {types}, not one of {sorted(_DECODED_TYPES)}", throttle_duration_sec=10.0
            )
            return
        self.destroy_timer(self._detect_timer)
        self._detect_timer = None
        self._subscribe(usable[0])  # a ConfigError (interface package missing) ends spin: exit code 2

    # ---- callbacks (executor thread) ---------------------------------------------------

    def _on_events(self: Node, raw: bytes) -> None:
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
        mounting = self._tf_mounting
        # the events name the camera's frame; a new mounting must reach the pipeline before their windows
        if (
            mounting is not None
            and windows
            and not self._cfg.frame_id
            and mounting.camera_frame_seen(windows[-1].events.frame_id)
        ):
            self._mounting_changed()
        for window in windows:
            self._worker.submit((window, received_ns))
        self._timings.add("callback", (time.monotonic_ns() - received_ns) / 1e6)

    def _on_drop(self: Node, item: tuple[Window, int]) -> None:
        self._pipeline.drop(item[0])
        dropped = self._pipeline.counters().windows_dropped
        self.get_logger().warning(
            f"inference is behind real time: {dropped} windows dropped so far "
            f"({self._cfg.backlog_policy}, max_backlog_windows={self._cfg.max_backlog_windows})",
            throttle_duration_sec=1.0,
        )

    def _on_reset(self: Node, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self._pipeline is None:
            response.success, response.message = False, "no event stream yet"
            return response
        self._pipeline.request_reset("~/reset service")
        self.get_logger().info("~/reset: the recurrent state is reset before the next window")
        response.success, response.message = True, "state reset before the next window"
        return response

    def _on_incompatible_qos(self: Node, event: QoSRequestedIncompatibleQoSInfo) -> None:
        policy = QoSPolicyKind(event.last_policy_kind).name
        self.get_logger().warning(
            f"a publisher on {self._topic} offers QoS incompatible with ours ({policy}): no events arrive from it; "
            f"drivers publish best-effort, so try reliability:=best_effort",
            throttle_duration_sec=5.0,
        )

    def _on_camera_info(self: Node, msg: CameraInfo) -> None:
        self._camera_info = msg
        self._pass_principal_row(f"camera_info {self._cfg.camera_info_topic}")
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

    def _on_tf_static(self: Node, msg: TFMessage) -> None:
        """A latched tf2_msgs/TFMessage: malformed transforms are logged and counted, the rest kept."""
        changed, refused = self._tf_mounting.add_message(msg)
        for reason in refused:
            self.get_logger().warning(f"{TF_STATIC_TOPIC}: ignoring a transform: {reason}", throttle_duration_sec=10.0)
        if changed:
            self._mounting_changed()

    def _mounting_changed(self: Node) -> None:
        """Log the ground frame's new state; the pipeline takes a new mounting from its next window."""
        mounting = self._tf_mounting
        log = self.get_logger().warning if mounting.state == REFUSED else self.get_logger().info
        log(mounting.status_line())
        if self._pipeline is not None:
            self._pipeline.set_ground(mounting.config)

    def _pass_principal_row(self: Node, source: str) -> None:
        """The CameraInfo's cy to the pipeline (the ground scale's horizon row); a malformed one is ignored, logged."""
        info = self._camera_info
        if self._pipeline is None or info is None or not self._cfg.ground_enabled:
            return
        try:
            cy = principal_row_from_camera_matrix(info.k, info.height)
        except ConfigError as err:
            self.get_logger().warning(f"ground scale: ignoring the cy of {source}: {err}", throttle_duration_sec=10.0)
            return
        self._pipeline.set_principal_row(cy, info.height)

    def _after_set_parameters(self: Node, params: list[Parameter]) -> None:
        """Apply accepted changes (rclpy has checked type and read-only before)."""
        for p in params:
            if p.name == "publish_color":
                self._publish_color = bool(p.value)

    def _on_stats_timer(self: Node) -> None:
        stats = self.stats()
        self._stats_pub.publish(String(data=stats_json(stats)))
        frame = (self._cfg.frame_id or self._topic) if self._cfg is not None else self.get_fully_qualified_name()
        array = DiagnosticArray(
            header=header(self.get_clock().now().nanoseconds, frame),
            status=[diagnostic_status(stats, self._prev_stats, name=f"{self.get_name()}: depth", hardware_id=frame)],
        )
        self._diag_pub.publish(array)
        if self._pipeline is not None and self._lifecycle_state == ACTIVE:
            self.get_logger().info(log_line(stats, self._prev_stats, self._stats_period_s))
        self._prev_stats = stats

    # ---- inference thread --------------------------------------------------------------

    def _process(self: Node, item: tuple[Window, int]) -> None:
        window, received_ns = item
        cfg = self._cfg
        start = time.perf_counter()
        frame = self._pipeline.infer(window)
        infer_ms = (time.perf_counter() - start) * 1e3
        hdr = header(frame.stamp_ns, cfg.frame_id or frame.frame_id)
        no_events = ~frame.extras["event_mask"] if cfg.mask_no_events else None
        depth = mask_invalid(frame.depth_m, *self._depth_range, no_events)
        self._depth_pub.publish(depth_image(depth, hdr))
        info = self._camera_info
        if self._info_pub is not None and info is not None:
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
        if self._points_pub is not None and self._points_pub.get_subscription_count() > 0:
            self._publish_points(depth, window, info, hdr)
        self._published += 1
        self._last_stamp_ns = frame.stamp_ns
        self._timings.add("latency", (time.monotonic_ns() - received_ns) / 1e6)
        self._timings.add("infer", infer_ms)

    def _publish_points(self: Node, depth: np.ndarray, window: Window, info: CameraInfo | None, hdr) -> None:
        """``~/points`` from this depth image; skipped (counted, logged) while the intrinsics do not fit it."""
        try:
            if info is None:
                msg = f"no CameraInfo on {self._cfg.camera_info_topic} yet"
                raise ConfigError(msg)
            if (info.height, info.width) != depth.shape:
                msg = f"camera_info is {info.width}x{info.height}, the depth image {depth.shape[1]}x{depth.shape[0]}"
                raise ConfigError(msg)
            intr = Intrinsics.from_k(info.k, info.width, info.height)
        except ConfigError as err:
            self._points_skipped += 1
            self.get_logger().warning(f"~/points skipped: {err}", throttle_duration_sec=10.0)
            return
        if any(d != 0.0 for d in info.d):
            self.get_logger().warning(
                "~/points: the camera_info has lens distortion, which the unprojection ignores",
                throttle_duration_sec=3600.0,
            )
        height, width = depth.shape
        intensity = None
        if self._cfg.points_intensity:
            intensity = event_counts(window.events.x, window.events.y, width, height)
        points = self._unprojector.points(depth, intr, intensity, organized=self._cfg.points_organized)
        msg = point_cloud2(points, hdr, self._points_buffer)
        self._points_pub.publish(msg)
        self._points_buffer = msg.data  # serialized by publish: reused for the next cloud of this size
        self._points_published += 1

    def _on_worker_error(self: Node, item: tuple[Window, int], err: BaseException) -> None:
        if self._closing or not rclpy.ok(context=self.context):
            return
        self.get_logger().error(
            f"inference failed on window at t={item[0].t_start_ns} ns ({type(err).__name__}: {err})",
            throttle_duration_sec=1.0,
        )

    # ---- public ------------------------------------------------------------------------

    def stats(self) -> dict:
        """The dict published on ``~/stats`` (:func:`e2depth_ros.node.stats.stats_dict` plus node state)."""
        pipeline = self._pipeline
        if pipeline is not None:
            camera = pipeline.camera_description()
        else:
            camera = self._camera_setup.describe() if self._camera_setup is not None else {}
        stats = stats_dict(
            pipeline.counters() if pipeline is not None else None,
            self._worker.counters() if self._worker is not None else WorkerCounters(),
            published=self._published,
            internal_errors=self._internal_errors,
            timings=self._timings.summary(),
            events_type=self._events_type,
            last_stamp_ns=self._last_stamp_ns,
            uptime_s=time.monotonic() - self._started,
            camera=camera,
            lifecycle_state=self._lifecycle_state,
            configure_error=self._configure_error,
            model=self._model.to_dict() if self._model is not None else None,
        )
        stats["points_published"] = self._points_published
        stats["points_skipped"] = self._points_skipped
        stats["ground_mounting"] = self._ground_mounting()
        # matched endpoints, as this node sees them: volatile images published while nobody has
        # matched ~/depth yet, or events sent before a player matched us, are lost without a trace
        stats["depth_subscribers"] = self._depth_pub.get_subscription_count() if self._worker is not None else 0
        stats["events_publishers"] = self._events_sub.get_publisher_count() if self._events_sub is not None else 0
        return stats

    def _ground_mounting(self) -> dict:
        """Where the ground scale's mounting comes from (``~/stats``): the parameters, /tf_static, or nowhere."""
        if self._tf_mounting is not None:
            return self._tf_mounting.describe()
        ground = self._cfg.ground if self._cfg is not None else None
        if ground is None:
            return {"source": "off"}
        return {"source": "parameters", "height_m": ground.camera_height_m, "pitch_deg": ground.pitch_deg}

    def close(self: Node) -> None:
        """Stop the inference thread and destroy the node (idempotent)."""
        if getattr(self, "_closed", False):
            return
        self._closed = self._closing = True
        worker = getattr(self, "_worker", None)
        if worker is not None:
            worker.stop()
        self.destroy_node()


def _destroy(node: Node, entity: object) -> None:
    from rclpy.publisher import Publisher
    from rclpy.service import Service
    from rclpy.subscription import Subscription
    from rclpy.timer import Timer

    for cls, destroy in (
        (Publisher, node.destroy_publisher),
        (Subscription, node.destroy_subscription),
        (Service, node.destroy_service),
        (Timer, node.destroy_timer),
    ):
        if isinstance(entity, cls):
            destroy(entity)
            return


def _help_epilog() -> str:
    rows = [f"  {s.name:<22} {s.default!r:<22} {s.description}" for s in PARAMETERS]
    return "ROS parameters (--ros-args -p name:=value, or --params-file FILE):\n" + "\n".join(rows)


def run_node(make_node: Callable[[], Node], argv: list[str] | None, *, prog: str, description: str) -> int:
    """The ``main`` of both executables: ``--help``, rclpy init, spin, exit code (0, or 2 on a bad start)."""
    args = sys.argv[1:] if argv is None else list(argv)
    from rclpy.utilities import remove_ros_args

    parser = argparse.ArgumentParser(
        prog=prog, description=description, epilog=_help_epilog(), formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.parse_args(remove_ros_args([prog, *args])[1:])
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] [%(name)s]: %(message)s", stream=sys.stderr)

    rclpy.init(args=[prog, *args])
    node = None
    try:
        node = make_node()
        rclpy.spin(node)
    except E2DepthError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        # A node destroyed right after it was created (a bad parameter, a bad checkpoint) crashed or hung in
        # rmw_fastrtps about once in 30 starts with other participants discovering it.  Nothing ran yet, so
        # nothing needs tearing down: the line above is the report, and the exit code says it.
        sys.stdout.flush()
        sys.stderr.flush()
        logging.shutdown()
        os._exit(EXIT_BAD_CONFIG)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # Ctrl-C / SIGTERM while the node was still being built: rclpy invalidated the context under it
    finally:
        if node is not None:
            node.close()
        rclpy.try_shutdown()
    return 0

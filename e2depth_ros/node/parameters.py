"""Every parameter of ``depth_node`` in one table, declared with descriptions and ranges.

:func:`declare_parameters` declares them all on a node; :func:`read_config` returns a
validated, frozen :class:`NodeConfig`; any bad value raises :class:`~e2depth_ros.errors.ConfigError`
naming the parameter and the value, so startup (or a lifecycle ``configure``) stops with one clear line.
All parameters except ``publish_color`` are read-only once the node runs: geometry,
bins and model settings change what the recurrent state means.  The plain node declares
them read-only; the lifecycle node declares them writable and refuses changes outside
``unconfigured`` itself (:func:`runtime_change_error`), so that a system manager can
re-configure it, e.g. with another checkpoint.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

from e2depth_ros.camera import CAMERA_MODES, SPLAT_MODES
from e2depth_ros.depth_encoding import DEFAULT_ALPHA, DEFAULT_MAX_DEPTH_M
from e2depth_ros.errors import ConfigError
from e2depth_ros.ground_scale import GroundScaleConfig
from e2depth_ros.model.precision import PRECISION_CHOICES
from e2depth_ros.node.inference_worker import BACKLOG_POLICIES
from e2depth_ros.node.qos import DEFAULT_EVENTS_DEPTH, RELIABILITY
from e2depth_ros.standstill_hold import HoldConfig

if TYPE_CHECKING:
    from rclpy.node import Node

__all__ = [
    "DVS_EVENT_ARRAY",
    "EVENTS_TYPES",
    "EVENT_PACKET",
    "PARAMETERS",
    "NodeConfig",
    "ParamSpec",
    "declare_parameters",
    "read_config",
    "read_value",
    "runtime_change_error",
]

# Same strings as msg_adapters.DVS_EVENT_ARRAY / EVENT_PACKET; repeated here so that
# parameter validation does not import the decoders.
DVS_EVENT_ARRAY = "dvs_msgs/msg/EventArray"
EVENT_PACKET = "event_camera_msgs/msg/EventPacket"
EVENTS_TYPES = ("auto", DVS_EVENT_ARRAY, EVENT_PACKET)
HOLD_DEFAULTS = HoldConfig()
_DEVICE_RE = re.compile(r"^(cpu|cuda(:\d+)?)$")
_REJECTED_VALUE_RE = re.compile(r"Invalid parameter value \((.*?)\) for parameter")


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One row of the table: name, default (its type is the parameter's type), constraints."""

    name: str
    default: bool | int | float | str
    description: str
    choices: tuple[str, ...] = ()
    low: float | None = None
    high: float | None = None
    read_only: bool = True

    def descriptor(self, *, read_only: bool | None = None) -> ParameterDescriptor:
        """``read_only`` overrides the table's flag (False: the caller enforces it, see the module docstring)."""
        constraints = []
        if self.choices:
            constraints.append("one of: " + ", ".join(self.choices))
        if self.low is not None:
            constraints.append(f"range [{self.low}, {self.high}]")
        desc = ParameterDescriptor(
            description=self.description,
            additional_constraints="; ".join(constraints),
            read_only=self.read_only if read_only is None else read_only,
        )
        if isinstance(self.default, float):
            # Dynamic typing so that ``window_ms:=50`` (an integer on the command line) is accepted;
            # the type and the range are checked in read_config.
            desc.dynamic_typing = True
            if self.low is not None:
                desc.floating_point_range = [FloatingPointRange(from_value=self.low, to_value=self.high, step=0.0)]
        elif isinstance(self.default, int) and not isinstance(self.default, bool) and self.low is not None:
            desc.integer_range = [IntegerRange(from_value=int(self.low), to_value=int(self.high), step=1)]
        return desc


PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("checkpoint", "", "E2Depth checkpoint (.pth.tar, official layouts included); empty = the shipped model"),
    ParamSpec("allow_random_weights", False, "demo only: run random weights when no checkpoint is found"),
    ParamSpec("device", "cpu", "torch device: cpu, cuda or cuda:N"),
    ParamSpec("precision", "fp32", "inference precision; auto = fastest faithful path", choices=PRECISION_CHOICES),
    ParamSpec(
        "num_threads",
        0,
        "torch CPU threads for inference; 0 = by precision: every core for fp32, 1 for compiled bf16/int8",
        low=0,
        high=1024,
    ),
    ParamSpec("window_ms", 50.0, "window duration in event time (ms); one depth image per window", low=0.1, high=1e4),
    ParamSpec("num_bins", 5, "temporal bins of the voxel grid; must match the checkpoint", low=1, high=64),
    ParamSpec("width", 0, "sensor width in pixels; 0 = from the messages", low=0, high=16384),
    ParamSpec("height", 0, "sensor height in pixels; 0 = from the messages", low=0, high=16384),
    ParamSpec("max_depth", DEFAULT_MAX_DEPTH_M, "D_max of the log-depth encoding (m); as trained", low=1e-3, high=1e5),
    ParamSpec("alpha", DEFAULT_ALPHA, "log-depth alpha; D_min = max_depth e^-alpha", low=1e-3, high=100.0),
    ParamSpec("min_range_m", 0.0, "depth below this is published as NaN; 0 = D_min of the encoding", low=0.0, high=1e5),
    ParamSpec("max_range_m", 0.0, "depth above this is published as NaN; 0 = max_depth", low=0.0, high=1e5),
    ParamSpec("mask_no_events", False, "publish NaN at pixels that saw no event in the window"),
    ParamSpec(
        "standstill_hold",
        True,
        "while the camera stands still (events fall to noise), repeat the last depth and keep the network's state",
    ),
    ParamSpec(
        "standstill_hold_ratio",
        HOLD_DEFAULTS.ratio,
        "a window is quiet below this share of the recent structured-event rate",
        low=1e-3,
        high=0.999,
    ),
    ParamSpec(
        "standstill_hold_max_fraction",
        HOLD_DEFAULTS.max_fraction,
        "... and when under this share of its events have a neighbour event (noise, not edges)",
        low=1e-3,
        high=1.0,
    ),
    ParamSpec(
        "standstill_hold_deep_ratio",
        HOLD_DEFAULTS.deep_ratio,
        "below this share of the recent rate a window is quiet whatever its neighbour events (no-noise sensors)",
        low=0.0,
        high=0.999,
    ),
    ParamSpec(
        "standstill_hold_max_s", HOLD_DEFAULTS.max_hold_s, "longest hold (s) before stepping again", low=0.05, high=1e6
    ),
    ParamSpec(
        "ground_camera_height_m",
        0.0,
        "the camera's height above a flat ground (m): rescale the depth to its geometry; 0 = off",
        low=0.0,
        high=100.0,
    ),
    ParamSpec(
        "ground_camera_pitch_deg",
        0.0,
        "the optical axis' angle above the horizon (deg, tilted down < 0), with ground_camera_height_m",
        low=-44.0,
        high=44.0,
    ),
    ParamSpec(
        "ground_monotone_columns",
        True,
        "with the ground scale: near depth never falls going up a column (streets; false under bridges, trees)",
    ),
    ParamSpec(
        "ground_frame",
        "",
        "a frame on the flat ground, z up (base_footprint): the camera's height and pitch from /tf_static; "
        "empty = ground_camera_height_m",
    ),
    ParamSpec("max_backlog_windows", 2, "windows waiting for inference before the policy drops", low=1, high=10000),
    ParamSpec("backlog_policy", "drop_oldest", "which window a full backlog discards", choices=BACKLOG_POLICIES),
    ParamSpec(
        "reset_on_time_jump_s",
        5.0,
        "an event-time gap larger than this (s), or any backwards jump, resets the recurrent state",
        low=1e-3,
        high=1e6,
    ),
    ParamSpec("publish_color", True, "publish ~/depth_color (rgb8 turbo) while subscribed", read_only=False),
    ParamSpec("events_topic", "/davis/left/events", "input topic (remappable)"),
    ParamSpec("events_type", "auto", "input message type; auto = from the graph", choices=EVENTS_TYPES),
    ParamSpec("frame_id", "", "frame_id of the outputs; empty = from the event messages"),
    ParamSpec("reliability", "best_effort", "QoS reliability of the event subscription", choices=tuple(RELIABILITY)),
    ParamSpec("qos_depth", DEFAULT_EVENTS_DEPTH, "QoS KEEP_LAST depth of the event subscription", low=1, high=100000),
    ParamSpec("camera_info_topic", "", "sensor_msgs/CameraInfo to republish on ~/camera_info with the depth header"),
    ParamSpec("camera_info_file", "", "camera_calibration YAML to publish on ~/camera_info with the depth header"),
    ParamSpec(
        "canonical_camera",
        "auto",
        "auto = run the network in the checkpoint's training camera when both focal lengths are known; off = never",
        choices=CAMERA_MODES,
    ),
    ParamSpec(
        "focal_px", 0.0, "input focal length in px; 0 = from camera_info_topic / camera_info_file", low=0.0, high=1e5
    ),
    ParamSpec(
        "canonical_focal_px",
        0.0,
        "override the checkpoint's training focal length (px); 0 = as recorded",
        low=0.0,
        high=1e5,
    ),
    ParamSpec("splat", "area", "sub-pixel placement of events in the canonical grid", choices=SPLAT_MODES),
    ParamSpec("publish_points", True, "publish ~/points (PointCloud2) while subscribed; needs a camera_info source"),
    ParamSpec("points_organized", True, "~/points keeps the image layout with NaN points; false drops invalid points"),
    ParamSpec("points_intensity", False, "add an intensity field to ~/points: the pixel's event count in the window"),
    ParamSpec("stats_period_s", 5.0, "period of ~/stats, /diagnostics and the log line (s)", low=0.05, high=3600.0),
)


@dataclass(frozen=True, slots=True)
class NodeConfig:
    """Validated parameter values (field names = parameter names)."""

    checkpoint: str
    allow_random_weights: bool
    device: str
    precision: str
    num_threads: int
    window_ms: float
    num_bins: int
    width: int
    height: int
    max_depth: float
    alpha: float
    min_range_m: float
    max_range_m: float
    mask_no_events: bool
    standstill_hold: bool
    standstill_hold_ratio: float
    standstill_hold_max_fraction: float
    standstill_hold_deep_ratio: float
    standstill_hold_max_s: float
    ground_camera_height_m: float
    ground_camera_pitch_deg: float
    ground_monotone_columns: bool
    ground_frame: str
    max_backlog_windows: int
    backlog_policy: str
    reset_on_time_jump_s: float
    publish_color: bool
    events_topic: str
    events_type: str
    frame_id: str
    reliability: str
    qos_depth: int
    camera_info_topic: str
    camera_info_file: str
    canonical_camera: str
    focal_px: float
    canonical_focal_px: float
    splat: str
    publish_points: bool
    points_organized: bool
    points_intensity: bool
    stats_period_s: float

    @property
    def window_ns(self) -> int:
        return round(self.window_ms * 1e6)

    @property
    def max_gap_ns(self) -> int:
        return round(self.reset_on_time_jump_s * 1e9)

    @property
    def hold(self) -> HoldConfig | None:
        """The standstill hold stage's settings; None when it is off."""
        if not self.standstill_hold:
            return None
        return HoldConfig(
            ratio=self.standstill_hold_ratio,
            max_fraction=self.standstill_hold_max_fraction,
            deep_ratio=self.standstill_hold_deep_ratio,
            max_hold_s=self.standstill_hold_max_s,
        )

    @property
    def ground_enabled(self) -> bool:
        """The ground scale runs: with a camera height given, or with one to come from /tf_static."""
        return self.ground_camera_height_m != 0 or bool(self.ground_frame)

    @property
    def ground(self) -> GroundScaleConfig | None:
        """The ground scale stage's settings from the parameters; None without a camera height."""
        return GroundScaleConfig.for_mounting(
            self.ground_camera_height_m, self.ground_camera_pitch_deg, monotone_columns=self.ground_monotone_columns
        )

    @property
    def valid_range_m(self) -> tuple[float, float]:
        """Depth outside ``[lo, hi]`` m is published as NaN; 0 means the encoding's representable end."""
        lo = self.min_range_m or self.max_depth * math.exp(-self.alpha)
        return lo, self.max_range_m or self.max_depth


def _coerce(spec: ParamSpec, value: object) -> bool | int | float | str:
    if isinstance(spec.default, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            msg = f"parameter {spec.name} must be a number, got {value!r}"
            raise ConfigError(msg)
        value = float(value)
        if not math.isfinite(value):
            msg = f"parameter {spec.name} must be finite, got {value!r}"
            raise ConfigError(msg)
    if spec.low is not None and not (spec.low <= value <= spec.high):  # type: ignore[operator]
        msg = f"parameter {spec.name} = {value!r} is outside [{spec.low}, {spec.high}]"
        raise ConfigError(msg)
    if spec.choices and value not in spec.choices:
        msg = f"parameter {spec.name} = {value!r} is not one of {', '.join(spec.choices)}"
        raise ConfigError(msg)
    return value  # type: ignore[return-value]


def _declare(node: Node, spec: ParamSpec, read_only: bool | None) -> None:
    try:
        node.declare_parameter(spec.name, spec.default, spec.descriptor(read_only=read_only))
    except InvalidParameterTypeException as err:
        msg = f"parameter {spec.name} has the wrong type: {err.args[0]}"
        raise ConfigError(msg) from err
    except InvalidParameterValueException as err:
        found = _REJECTED_VALUE_RE.search(str(err))
        value = found.group(1) if found else "?"
        msg = f"parameter {spec.name} = {value} is outside [{spec.low}, {spec.high}]"
        raise ConfigError(msg) from err


def _value(node: Node, spec: ParamSpec) -> object:
    param = node.get_parameter(spec.name)
    return spec.default if param.type_ == ParameterType.PARAMETER_NOT_SET else param.value


def _check_consistency(cfg: NodeConfig) -> None:
    if not _DEVICE_RE.match(cfg.device):
        msg = f"parameter device = {cfg.device!r} is not cpu, cuda or cuda:N"
        raise ConfigError(msg)
    if (cfg.width == 0) != (cfg.height == 0):
        msg = f"parameters width = {cfg.width} and height = {cfg.height}: set both or neither (0 = from the messages)"
        raise ConfigError(msg)
    if cfg.reset_on_time_jump_s * 1e3 <= cfg.window_ms:
        msg = f"parameter reset_on_time_jump_s = {cfg.reset_on_time_jump_s} must exceed window_ms = {cfg.window_ms} ms"
        raise ConfigError(msg)
    lo, hi = cfg.valid_range_m
    if lo >= hi:
        msg = f"parameters min_range_m = {cfg.min_range_m} and max_range_m = {cfg.max_range_m}: empty valid range"
        raise ConfigError(msg)
    if cfg.camera_info_topic and cfg.camera_info_file:
        msg = "parameters camera_info_topic and camera_info_file are exclusive: set at most one"
        raise ConfigError(msg)
    if not cfg.events_topic:
        msg = "parameter events_topic must not be empty"
        raise ConfigError(msg)
    if cfg.ground_frame and (cfg.ground_camera_height_m or cfg.ground_camera_pitch_deg):
        msg = (
            f"parameter ground_frame = {cfg.ground_frame!r} takes the camera's height and pitch from /tf_static: "
            f"leave ground_camera_height_m and ground_camera_pitch_deg at 0 (got {cfg.ground_camera_height_m:g}, "
            f"{cfg.ground_camera_pitch_deg:g})"
        )
        raise ConfigError(msg)
    if cfg.ground_frame and (not cfg.ground_frame.lstrip("/") or any(c.isspace() for c in cfg.ground_frame)):
        msg = f"parameter ground_frame = {cfg.ground_frame!r} is not a frame name"
        raise ConfigError(msg)
    if cfg.standstill_hold_deep_ratio > cfg.standstill_hold_ratio:
        msg = (
            f"parameter standstill_hold_deep_ratio = {cfg.standstill_hold_deep_ratio} must not exceed "
            f"standstill_hold_ratio = {cfg.standstill_hold_ratio}"
        )
        raise ConfigError(msg)


_SPECS = {spec.name: spec for spec in PARAMETERS}


def declare_parameters(node: Node, *, read_only: bool | None = None) -> None:
    """Declare every parameter of :data:`PARAMETERS` (``read_only=False``: all writable, see module docstring).

    Raises ConfigError for an override of the wrong type or outside its range.
    """
    for spec in PARAMETERS:
        if not node.has_parameter(spec.name):
            _declare(node, spec, read_only)


def read_value(node: Node, name: str) -> bool | int | float | str:
    """One declared parameter's current value, checked as :func:`read_config` checks it."""
    spec = _SPECS[name]
    return _coerce(spec, _value(node, spec))


def read_config(node: Node) -> NodeConfig:
    """The validated values of every parameter (declaring them first where that has not happened)."""
    declare_parameters(node)
    values = {spec.name: _coerce(spec, _value(node, spec)) for spec in PARAMETERS}
    cfg = NodeConfig(**values)
    _check_consistency(cfg)
    return cfg


def runtime_change_error(name: str, configured: bool) -> str | None:
    """Why ``name`` may not change now (None: it may); ``configured``: the model is loaded."""
    spec = _SPECS.get(name)
    if spec is None or not spec.read_only or not configured:
        return None
    return f"parameter {name} can only change while the node is unconfigured (cleanup, set it, configure again)"


assert {f.name for f in fields(NodeConfig)} == {s.name for s in PARAMETERS}, "NodeConfig and PARAMETERS disagree"

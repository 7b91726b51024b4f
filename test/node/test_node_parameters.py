"""Parameter table: declared with descriptors, overrides validated, params/*.yaml files valid."""

from __future__ import annotations

from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node

from e2depth_ros.errors import ConfigError
from e2depth_ros.node.parameters import PARAMETERS, read_config

PARAMS_DIR = Path(__file__).resolve().parents[2] / "params"


@pytest.fixture
def make_node(ros_domain_id):
    context = Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    nodes: list[Node] = []

    def make(*ros_args: str) -> Node:
        node = Node("depth_node", context=context, cli_args=["--ros-args", *ros_args], start_parameter_services=False)
        nodes.append(node)
        return node

    yield make
    for node in nodes:
        node.destroy_node()
    rclpy.try_shutdown(context=context)


def test_defaults_are_declared_with_descriptions(make_node):
    node = make_node()
    cfg = read_config(node)
    assert (cfg.window_ms, cfg.num_bins, cfg.width, cfg.height) == (50.0, 5, 0, 0)
    assert (cfg.max_depth, cfg.alpha, cfg.events_topic) == (80.0, 3.70378, "/davis/left/events")
    assert cfg.window_ns == 50_000_000 and cfg.max_gap_ns == 5_000_000_000
    for spec in PARAMETERS:
        desc = node.describe_parameter(spec.name)
        assert desc.description == spec.description
        assert desc.read_only == (spec.name != "publish_color")
    assert node.describe_parameter("num_bins").integer_range[0].from_value == 1
    assert node.describe_parameter("window_ms").floating_point_range[0].to_value == pytest.approx(1e4)
    assert "drop_oldest" in node.describe_parameter("backlog_policy").additional_constraints


def test_standstill_hold_is_on_by_default_and_configurable(make_node):
    from e2depth_ros.standstill_hold import HoldConfig

    assert read_config(make_node()).hold == HoldConfig()
    cfg = read_config(make_node("-p", "standstill_hold_ratio:=0.1", "-p", "standstill_hold_max_s:=5"))
    assert cfg.hold == HoldConfig(ratio=0.1, max_hold_s=5.0)
    cfg = read_config(make_node("-p", "standstill_hold_deep_ratio:=0.0"))
    assert cfg.hold == HoldConfig(deep_ratio=0.0)
    assert read_config(make_node("-p", "standstill_hold:=false")).hold is None


def test_integer_on_the_command_line_is_accepted_for_a_float(make_node):
    cfg = read_config(make_node("-p", "window_ms:=20", "-p", "reset_on_time_jump_s:=2"))
    assert cfg.window_ms == 20.0 and isinstance(cfg.window_ms, float) and cfg.window_ns == 20_000_000


@pytest.mark.parametrize(
    ("arg", "match"),
    [
        ("num_bins:=0", r"parameter num_bins = 0 is outside \[1, 64\]"),
        ("window_ms:=-5.0", r"parameter window_ms = -5.0 is outside"),
        ("window_ms:=fast", "parameter window_ms must be a number, got 'fast'"),
        ("num_bins:=2.5", "parameter num_bins has the wrong type"),
        ("device:=gpu0", "parameter device = 'gpu0' is not cpu, cuda or cuda:N"),
        ("precision:=int4", "parameter precision = 'int4' is not one of"),
        ("events_type:=sensor_msgs/msg/Image", "parameter events_type = 'sensor_msgs/msg/Image' is not one of"),
        ("reliability:=sometimes", "parameter reliability = 'sometimes'"),
        ("backlog_policy:=lifo", "parameter backlog_policy = 'lifo'"),
        ("width:=346", "width = 346 and height = 0: set both or neither"),
        ("reset_on_time_jump_s:=0.02", "reset_on_time_jump_s = 0.02 must exceed window_ms = 50.0"),
        ("max_range_m:=1.5", "min_range_m = 0.0 and max_range_m = 1.5: empty valid range"),
        ("events_topic:=''", "events_topic must not be empty"),
        ("standstill_hold_ratio:=1.0", r"parameter standstill_hold_ratio = 1.0 is outside \[0.001, 0.999\]"),
        ("standstill_hold_deep_ratio:=0.5", "deep_ratio = 0.5 must not exceed standstill_hold_ratio = 0.35"),
    ],
)
def test_bad_values_name_the_parameter_and_value(make_node, arg, match):
    with pytest.raises(ConfigError, match=match):
        read_config(make_node("-p", arg))


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (("ground_frame:=base_footprint", "ground_camera_height_m:=1.5"), "leave ground_camera_height_m and"),
        (("ground_frame:=base_footprint", "ground_camera_pitch_deg:=-3.0"), r"pitch_deg at 0 \(got 0, -3\)"),
        (("ground_frame:=/",), "ground_frame = '/' is not a frame name"),
        (("ground_frame:='base footprint'",), "is not a frame name"),
    ],
)
def test_the_ground_frame_replaces_the_mounting_parameters(make_node, args, match):
    with pytest.raises(ConfigError, match=match):
        read_config(make_node(*(a for arg in args for a in ("-p", arg))))
    cfg = read_config(make_node("-p", "ground_frame:=base_footprint"))
    assert cfg.ground_enabled and cfg.ground is None  # the stage's settings come once /tf_static resolves
    assert not read_config(make_node()).ground_enabled


@pytest.mark.parametrize("name", ["davis346.yaml", "prophesee_evt3.yaml"])
def test_shipped_params_files_are_valid_and_complete(make_node, name):
    path = PARAMS_DIR / name
    node = make_node("--params-file", str(path))
    cfg = read_config(node)
    text = path.read_text()
    for spec in PARAMETERS:
        if spec.name in text:
            assert node.get_parameter(spec.name).value == getattr(cfg, spec.name)
    assert cfg.reliability == "best_effort" and cfg.window_ms == 50.0
    if name == "davis346.yaml":
        assert (cfg.width, cfg.height, cfg.events_topic) == (346, 260, "/davis/left/events")
    else:
        assert (cfg.events_type, cfg.events_topic) == ("event_camera_msgs/msg/EventPacket", "/event_camera/events")

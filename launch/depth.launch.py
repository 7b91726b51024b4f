"""Start the E2Depth node: the plain ``depth_node`` or the managed ``depth_lifecycle_node``.

Examples::

    ros2 launch e2depth_ros depth.launch.py                              # DAVIS346 parameters
    ros2 launch e2depth_ros depth.launch.py lifecycle:=true              # managed, configured and activated
    ros2 launch e2depth_ros depth.launch.py lifecycle:=true autostart:=false   # left unconfigured for a manager
    ros2 launch e2depth_ros depth.launch.py namespace:=robot1 events_topic:=/event_camera/events \\
        params_file:=$(ros2 pkg prefix --share e2depth_ros)/params/prophesee_evt3.yaml

``ros2 launch e2depth_ros depth.launch.py --show-args`` lists the arguments.  The
parameters of the params file's ``depth_node`` (or ``/depth_node``, ``/**``, or the
namespaced name) section are passed to the node as a dict, so a ``namespace`` does not
make them miss the node; the other arguments override them when given.
"""

from __future__ import annotations

from pathlib import Path

import yaml
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from launch_ros.substitutions import FindPackageShare
from lifecycle_msgs.msg import Transition

from launch import LaunchContext, LaunchDescription

PACKAGE = "e2depth_ros"
NODE_NAME = "depth_node"

ARGUMENTS = (
    ("params_file", PathJoinSubstitution([FindPackageShare(PACKAGE), "params", "davis346.yaml"]),
     "ros__parameters YAML for the node"),
    ("namespace", "", "namespace of the node (its outputs are <namespace>/depth_node/...)"),
    ("events_topic", "", "input event topic; empty = the params file's events_topic"),
    ("camera_info_topic", "", "CameraInfo topic (intrinsics, canonical camera, ~/points); replaces a file source"),
    ("camera_info_file", "", "camera_calibration YAML instead of a topic; replaces a topic source"),
    ("checkpoint", "", "E2Depth checkpoint; empty = the params file's (or the shipped model)"),
    ("camera_height_m", "", "camera height above a flat ground (m) for the ground scale; empty = the params file's"),
    ("camera_pitch_deg", "", "optical axis above the horizon (deg, down < 0); empty = the params file's"),
    ("ground_frame", "", "frame on the flat ground (z up, e.g. base_footprint): the camera's mounting from "
                         "/tf_static instead of the params file's height and pitch; empty = the params file's"),
    ("use_sim_time", "false", "use /clock (bag playback with --clock)"),
    ("lifecycle", "false", "true: run the managed depth_lifecycle_node instead of depth_node"),
    ("autostart", "true", "lifecycle only: configure and activate the node at launch"),
    ("log_level", "info", "ROS log level of the node"),
)  # fmt: skip


def _is_true(value: str) -> bool:
    return value.strip().lower() in {"true", "1", "yes", "on"}


def _number(name: str, value: str) -> float:
    """A launch argument that must be a number of metres or degrees; a clear error otherwise."""
    try:
        return float(value)
    except ValueError:
        msg = f"launch argument {name} must be a number, got {value!r}"
        raise ValueError(msg) from None


def _file_parameters(path: str, fqn: str) -> dict:
    """The node's ``ros__parameters`` from a params file: ``/**`` first, then the bare and the full name."""
    doc = yaml.safe_load(Path(path).read_text()) or {}
    params: dict = {}
    for key in ("/**", NODE_NAME, f"/{NODE_NAME}", fqn):
        section = doc.get(key) or {}
        params.update(section.get("ros__parameters") or {})
    return params


def _nodes(context: LaunchContext) -> list:
    arg = {name: LaunchConfiguration(name).perform(context) for name, _, _ in ARGUMENTS}
    namespace = arg["namespace"].strip("/")
    fqn = f"/{namespace}/{NODE_NAME}" if namespace else f"/{NODE_NAME}"
    params = _file_parameters(arg["params_file"], fqn)
    params["use_sim_time"] = _is_true(arg["use_sim_time"])
    for name in ("events_topic", "checkpoint"):
        if arg[name]:
            params[name] = arg[name]
    if arg["ground_frame"]:  # replaces the file's mounting; with camera_height_m too, the node refuses both
        params.update(ground_frame=arg["ground_frame"], ground_camera_height_m=0.0, ground_camera_pitch_deg=0.0)
    for name, param in (("camera_height_m", "ground_camera_height_m"), ("camera_pitch_deg", "ground_camera_pitch_deg")):
        if arg[name]:
            params[param] = _number(name, arg[name])
    if arg["camera_info_topic"]:
        params.update(camera_info_topic=arg["camera_info_topic"], camera_info_file="")
    if arg["camera_info_file"]:  # both given: the node refuses them with one clear error
        params.update(camera_info_file=arg["camera_info_file"], camera_info_topic=arg["camera_info_topic"])
    common = {
        "package": PACKAGE,
        "name": NODE_NAME,
        "namespace": namespace,
        "parameters": [params],
        "ros_arguments": ["--log-level", arg["log_level"]],
        "output": "screen",
    }
    if not _is_true(arg["lifecycle"]):
        return [Node(executable="depth_node", **common)]
    node = LifecycleNode(executable="depth_lifecycle_node", **common)
    if not _is_true(arg["autostart"]):
        return [node]

    def transition(transition_id: int) -> EmitEvent:
        return EmitEvent(
            event=ChangeState(lifecycle_node_matcher=lambda action: action is node, transition_id=transition_id)
        )

    activate_when_configured = RegisterEventHandler(
        OnStateTransition(target_lifecycle_node=node, start_state="configuring", goal_state="inactive",
                          entities=[transition(Transition.TRANSITION_ACTIVATE)])
    )  # fmt: skip
    return [node, activate_when_configured, transition(Transition.TRANSITION_CONFIGURE)]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription(
        [*(DeclareLaunchArgument(name, default_value=default, description=desc) for name, default, desc in ARGUMENTS),
         OpaqueFunction(function=_nodes)]
    )  # fmt: skip

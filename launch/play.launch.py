"""Play a bag into the E2Depth node: ``e2depth play`` plus ``depth.launch.py``.

Examples::

    ros2 launch e2depth_ros play.launch.py bag:=outdoor_day1.mcap
    ros2 launch e2depth_ros play.launch.py bag:=outdoor_day1.mcap rate:=0.5 loop:=true use_sim_time:=true
    ros2 launch e2depth_ros play.launch.py bag:=run.bag checkpoint:=my.pth.tar lifecycle:=true

Playback starts once the node has subscribed to the events topic (``--wait-for``), so a
node that is still loading its model misses nothing.  ``use_sim_time:=true`` makes
playback publish ``/clock`` and the node run on it.  The node's arguments are
``depth.launch.py``'s (``ros2 launch e2depth_ros play.launch.py --show-args``).
"""

from __future__ import annotations

from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription, OpaqueFunction
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchContext, LaunchDescription

PACKAGE = "e2depth_ros"

PLAY_ARGUMENTS = (
    ("bag", None, "the bag to play: rosbag2 directory, .mcap/.db3 file or ROS 1 .bag"),
    ("rate", "1.0", "playback speed factor"),
    ("loop", "false", "start the bag again at its end"),
    ("start", "0.0", "skip the first S seconds of the bag"),
    ("duration", "0", "play only this many seconds of the bag (0 = to the end)"),
    ("reliability", "auto",
     "playback QoS: auto (recorded offers, else sensor data best effort), reliable or best_effort"),
    ("events_topic", "/davis/left/events", "the bag's event topic, which the node reads"),
    ("wait_timeout", "120", "seconds to wait for the node's subscription before giving up"),
)  # fmt: skip
#: depth.launch.py arguments passed through (events_topic and use_sim_time are set here)
NODE_ARGUMENTS = ("params_file", "namespace", "checkpoint", "camera_info_topic", "camera_info_file", "lifecycle",
                  "autostart", "log_level")  # fmt: skip


def _is_true(value: str) -> bool:
    return value.strip().lower() in {"true", "1", "yes", "on"}


def _play(context: LaunchContext) -> list:
    arg = {name: LaunchConfiguration(name).perform(context) for name, _, _ in PLAY_ARGUMENTS}
    sim_time = _is_true(LaunchConfiguration("use_sim_time").perform(context))
    cmd = [arg["bag"], "--rate", arg["rate"], "--start", arg["start"], "--reliability", arg["reliability"]]
    cmd += ["--wait-for", arg["events_topic"], "--wait-timeout", arg["wait_timeout"]]
    if float(arg["duration"]) > 0:
        cmd += ["--duration", arg["duration"]]
    if _is_true(arg["loop"]):
        cmd.append("--loop")
    if sim_time:
        cmd.append("--clock")
    return [Node(package=PACKAGE, executable="play", name="e2depth_play", arguments=cmd, output="screen")]


def generate_launch_description() -> LaunchDescription:
    declared = [
        DeclareLaunchArgument(name, description=desc, **({} if default is None else {"default_value": default}))
        for name, default, desc in PLAY_ARGUMENTS
    ]
    declared.append(DeclareLaunchArgument("use_sim_time", default_value="false", description="node on /clock"))
    depth = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(PathJoinSubstitution([FindPackageShare(PACKAGE), "launch", "depth.launch.py"])),
        launch_arguments={
            "events_topic": LaunchConfiguration("events_topic"),
            "use_sim_time": LaunchConfiguration("use_sim_time"),
            **{name: LaunchConfiguration(name) for name in NODE_ARGUMENTS},
        }.items(),
    )
    node_defaults = [
        DeclareLaunchArgument(name, default_value=default, description=f"depth.launch.py {name}")
        for name, default in (("namespace", ""), ("checkpoint", ""), ("camera_info_topic", ""),
                              ("camera_info_file", ""), ("lifecycle", "false"), ("autostart", "true"),
                              ("log_level", "info"),
                              ("params_file", PathJoinSubstitution([FindPackageShare(PACKAGE), "params",
                                                                    "davis346.yaml"])))
    ]  # fmt: skip
    return LaunchDescription([*declared, *node_defaults, depth, OpaqueFunction(function=_play)])

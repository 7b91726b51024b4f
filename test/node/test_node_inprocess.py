"""DepthNode constructed in this process: run-time parameter changes, ~/reset before any stream, stats."""

from __future__ import annotations

import os

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from e2depth_ros.errors import CheckpointError
from e2depth_ros.node.depth_node import DepthNode


@pytest.fixture
def make_node(tmp_path, ros_domain_id):
    contexts: list[Context] = []
    nodes: list[DepthNode] = []
    ns = f"/e2d_inproc_{os.getpid()}"

    def make(*params: str) -> tuple[DepthNode, Context]:
        context = Context()
        args = ["depth_node", "--ros-args", "-r", f"__ns:={ns}"]
        for p in params:
            args += ["-p", p]
        rclpy.init(args=args, context=context, domain_id=ros_domain_id)
        contexts.append(context)
        node = DepthNode(context=context)
        nodes.append(node)
        return node, context

    yield make
    for node in nodes:
        node.close()
    for context in contexts:
        rclpy.try_shutdown(context=context)


def test_publish_color_can_change_at_run_time_and_the_rest_is_read_only(make_node, tiny_checkpoint):
    node, _ = make_node(f"checkpoint:={tiny_checkpoint}", "events_type:=auto")
    assert node.set_parameters([Parameter("publish_color", value=False)])[0].successful
    assert node.get_parameter("publish_color").value is False and node._publish_color is False
    assert not node.set_parameters([Parameter("publish_color", value="yes")])[0].successful
    assert node.set_parameters([Parameter("publish_color", value=True)])[0].successful and node._publish_color
    result = node.set_parameters([Parameter("window_ms", value=20.0)])[0]
    assert not result.successful and "read-only" in result.reason
    assert node.get_parameter("window_ms").value == 50.0


def test_reset_before_any_stream_says_so_and_stats_are_empty(make_node, tiny_checkpoint):
    node, context = make_node(f"checkpoint:={tiny_checkpoint}", "events_type:=auto")
    client_node = rclpy.create_node("reset_client", context=context)
    client = client_node.create_client(Trigger, node.resolve_service_name("~/reset"))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(client_node)
    assert client.wait_for_service(timeout_sec=10.0)
    future = client.call_async(Trigger.Request())
    executor.spin_until_future_complete(future, timeout_sec=10.0)
    assert future.result().success is False and "no event stream" in future.result().message
    stats = node.stats()
    assert stats["events_type"] == "" and stats["published"] == 0 and stats["backlog"] == 0
    executor.shutdown()
    client_node.destroy_node()


def test_random_weights_need_an_explicit_opt_in(make_node, tmp_path, monkeypatch):
    from e2depth_ros.node import model_loading

    monkeypatch.setattr(model_loading, "shipped_checkpoint", lambda: None)  # as if models/ were empty
    with pytest.raises(CheckpointError, match="allow_random_weights:=true"):
        make_node()
    node, _ = make_node("allow_random_weights:=true", "width:=16", "height:=16")
    assert node.stats()["published"] == 0


@pytest.mark.parametrize("hold", ["true", "false"])
def test_a_stop_in_the_stream_is_held_and_counted(make_node, tiny_checkpoint, scene, hold):
    """Events through the node's own callback and inference thread: the stop's windows repeat the depth."""
    import time

    import numpy as np

    from e2depth_ros.types import EventBatch
    from msg_adapters import encode_event_array

    node, _ = make_node(
        f"checkpoint:={tiny_checkpoint}", "events_type:=dvs_msgs/msg/EventArray", "max_backlog_windows:=1000",
        f"standstill_hold:={hold}",
    )  # fmt: skip
    ms, t0 = scene.ms, 1_000_000_000
    ys, xs = np.mgrid[0 : scene.height : 4, 0 : scene.width : 4]
    t_noise = t0 + 300 * ms + np.linspace(0, 200 * ms - 1, xs.size).astype(np.int64)
    noise = EventBatch(xs.ravel().astype(np.uint16), ys.ravel().astype(np.uint16), t_noise,
                       np.ones(xs.size, np.int8), scene.width, scene.height, "davis_left")  # fmt: skip
    batches = [scene.moving_bar(t0, 300 * ms), noise, scene.moving_bar(t0 + 500 * ms, 150 * ms)]
    for batch in batches:
        for part in scene.split(batch, int(batch.t[0]), 10 * ms):
            node._on_events(encode_event_array(part))
    deadline = time.monotonic() + 60.0
    while node.stats().get("windows_inferred", 0) < 12 and time.monotonic() < deadline:
        time.sleep(0.05)
    stats = node.stats()
    assert stats["windows_inferred"] == 12 and stats["windows_dropped"] == 0
    assert stats["windows_held"] == (4 if hold == "true" else 0)  # the stop's 200 ms
    assert stats["ground_scale"] == 1.0 and stats["ground_skipped"] == 0  # off by default


def _stats_after_a_moving_bar(make_node, scene, *params: str, before=None) -> dict:
    """A node with ``params`` fed 300 ms of a moving bar through its own callback: its stats after 5 windows.

    ``before``: called with the node before the events (e.g. to hand it transforms).
    """
    import time

    from msg_adapters import encode_event_array

    node, _ = make_node("events_type:=dvs_msgs/msg/EventArray", "max_backlog_windows:=1000", *params)
    if before is not None:
        before(node)
    batch = scene.moving_bar(1_000_000_000, 300 * scene.ms)
    for part in scene.split(batch, int(batch.t[0]), 10 * scene.ms):
        node._on_events(encode_event_array(part))
    deadline = time.monotonic() + 60.0
    while node.stats().get("windows_inferred", 0) < 5 and time.monotonic() < deadline:
        time.sleep(0.05)
    return node.stats()


def test_the_camera_height_rescales_the_depth_and_is_reported(make_node, tiny_checkpoint, scene):
    """With ``ground_camera_height_m`` and a focal length the node applies the ground scale; without one it says so."""

    def run(*params: str) -> dict:
        return _stats_after_a_moving_bar(
            make_node, scene, f"checkpoint:={tiny_checkpoint}", "ground_camera_height_m:=2.0",
            "ground_camera_pitch_deg:=-2.0", *params,
        )  # fmt: skip

    scaled = run("focal_px:=50.0")
    assert scaled["windows_inferred"] == 5 and scaled["ground_skipped"] == 0
    assert scaled["ground_scale"] != 1.0
    plain_columns = run("focal_px:=50.0", "ground_monotone_columns:=false")
    assert plain_columns["ground_scale"] == pytest.approx(scaled["ground_scale"], rel=1e-6)  # priors leave the scale
    blind = run()  # no focal_px and no camera_info: the ground plane is unknown
    assert blind["ground_skipped"] == blind["windows_inferred"] == 5 and blind["ground_scale"] == 1.0


def test_the_ground_scale_takes_its_horizon_from_the_camera_calibration(
    make_node, tiny_checkpoint, scene, tmp_path, write_calibration
):
    """The calibration's cy sets the ground plane's horizon; a cy outside the image is refused at configure."""
    from sensor_msgs.msg import CameraInfo

    from e2depth_ros.errors import ConfigError

    def run(*params: str) -> float:
        stats = _stats_after_a_moving_bar(
            make_node, scene, f"checkpoint:={tiny_checkpoint}", "ground_camera_height_m:=6.0", "focal_px:=50.0", *params
        )
        assert stats["windows_inferred"] == 5 and stats["ground_skipped"] == 0
        return stats["ground_scale"]

    w, h = scene.width, scene.height
    centred = run(f"camera_info_file:={write_calibration(tmp_path / 'centre.yaml', w, h, (h - 1) / 2)}")
    assert run() == pytest.approx(centred, rel=1e-6)  # no calibration: the centre row, the same plane
    shifted = run(f"camera_info_file:={write_calibration(tmp_path / 'high.yaml', w, h, (h - 1) / 2 - 6)}")
    assert 1 / 2.5 < shifted < 2.5 and shifted != pytest.approx(centred, rel=1e-3)  # not clamped: the plane moved
    node, _ = make_node(
        f"checkpoint:={tiny_checkpoint}", "events_type:=dvs_msgs/msg/EventArray", "ground_camera_height_m:=6.0",
        "camera_info_topic:=camera_info_in",
    )  # fmt: skip
    info = CameraInfo(width=w, height=h, k=[50.0, 0.0, w / 2, 0.0, 50.0, 3.0 * h, 0.0, 0.0, 1.0])
    node._on_camera_info(info)  # a driver's broken calibration: logged and ignored, the node goes on
    assert node._pipeline._principal_row is None and node._camera_setup.input_focal_px == 50.0
    info.k[5] = (h - 1) / 2 - 6
    node._on_camera_info(info)
    assert node._pipeline._principal_row == ((h - 1) / 2 - 6, h)
    with pytest.raises(ConfigError, match="invalid cy"):
        make_node(
            f"checkpoint:={tiny_checkpoint}", "ground_camera_height_m:=6.0",
            f"camera_info_file:={write_calibration(tmp_path / 'bad.yaml', w, h, 3 * h)}",
        )  # fmt: skip


def test_the_mounting_from_tf_static_scales_as_the_same_mounting_given_as_parameters(
    make_node, tiny_checkpoint, scene, transform_stamped
):
    """``ground_frame``: the camera's height and pitch from a TFMessage, looked up to the events' frame_id."""
    import math

    from tf2_msgs.msg import TFMessage

    half = math.radians(2.0) / 2  # the mount pitched 2 deg down about its y axis
    robot = TFMessage(transforms=[
        transform_stamped("base_footprint", "base_link", (0.0, 0.0, 0.5)),
        transform_stamped("base_link", "davis_mount", (0.0, 0.0, 1.5), (0.0, math.sin(half), 0.0, math.cos(half))),
        transform_stamped("davis_mount", "davis_left", q=(-0.5, 0.5, -0.5, 0.5)),  # the events' frame_id, optical
    ])  # fmt: skip
    common = (f"checkpoint:={tiny_checkpoint}", "focal_px:=50.0")
    given = _stats_after_a_moving_bar(
        make_node, scene, *common, "ground_camera_height_m:=2.0", "ground_camera_pitch_deg:=-2.0"
    )
    assert given["ground_mounting"] == {"source": "parameters", "height_m": 2.0, "pitch_deg": -2.0}
    from_tf = _stats_after_a_moving_bar(
        make_node, scene, *common, "ground_frame:=base_footprint", before=lambda node: node._on_tf_static(robot)
    )
    assert from_tf["windows_inferred"] == 5 and from_tf["ground_skipped"] == 0
    assert from_tf["ground_scale"] == pytest.approx(given["ground_scale"], rel=1e-5) != 1.0
    mounting = from_tf["ground_mounting"]
    assert (mounting["source"], mounting["state"], mounting["camera_frame"]) == ("tf", "resolved", "davis_left")
    assert mounting["height_m"] == pytest.approx(2.0) and mounting["pitch_deg"] == pytest.approx(-2.0)
    # transforms that never reach the events' frame: the depth keeps the network's scale, and stats say why
    waiting = _stats_after_a_moving_bar(
        make_node, scene, *common, "ground_frame:=map", before=lambda node: node._on_tf_static(robot)
    )
    assert waiting["ground_scale"] == 1.0 and waiting["ground_mounting"]["state"] == "waiting"
    assert "no transform connects 'map' and 'davis_left'" in waiting["ground_mounting"]["reason"]
    assert _stats_after_a_moving_bar(make_node, scene, *common)["ground_mounting"] == {"source": "off"}

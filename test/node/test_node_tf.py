"""``ground_frame`` on a real graph: the mounting comes from latched /tf_static publishers in another process.

A peer process latches the robot's transforms from two nodes (as a robot_state_publisher and a
static_transform_publisher would) before the depth node starts; the node must receive both
(transient local), connect ``base_footprint`` to the events' optical frame, and publish the
same depth as the pipeline given that height and pitch directly.
"""

from __future__ import annotations

import json
import math
import pickle
import signal
import sys
from pathlib import Path

import numpy as np
import pytest

from e2depth_ros.camera import CameraSetup
from e2depth_ros.ground_scale import GroundScaleConfig
from e2depth_ros.model import DepthEstimator, load_checkpoint
from e2depth_ros.pipeline import DepthPipeline
from msg_adapters import DVS_EVENT_ARRAY, encode_event_array

pytestmark = [pytest.mark.ros, pytest.mark.slow]

HERE = Path(__file__).parent
NODE = [sys.executable, "-m", "e2depth_ros.node.depth_node"]
MS, T0 = 1_000_000, 1_000_000_000
PITCH_DOWN_DEG = 3.0


def _robot_links() -> list:
    half = math.radians(PITCH_DOWN_DEG) / 2
    robot = [
        ["base_footprint", "base_link", [0.0, 0.0, 0.4], [0.0, 0.0, 0.0, 1.0]],
        ["base_link", "davis_mount", [0.3, 0.0, 1.4], [0.0, math.sin(half), 0.0, math.cos(half)]],
    ]
    camera = [["davis_mount", "davis_left", [0.0, 0.0, 0.0], [-0.5, 0.5, -0.5, 0.5]]]  # optical
    return [robot, camera]


def test_the_node_takes_its_ground_scale_from_latched_tf_static(
    ros_spawn, unique_topic, tmp_path, scene, tiny_checkpoint
):
    links = tmp_path / "links.json"
    links.write_text(json.dumps(_robot_links()))
    peer = ros_spawn([sys.executable, HERE / "tf_static_peer.py", links])
    peer.wait_for("published")

    ns = unique_topic("tf").rsplit("/", 1)[0]
    args = [*NODE, "--ros-args", "-r", f"__ns:={ns}"]
    for p in (
        f"checkpoint:={tiny_checkpoint}", f"events_topic:={ns}/events", f"events_type:={DVS_EVENT_ARRAY}",
        "reliability:=reliable", "max_backlog_windows:=1000", "num_threads:=1", "stats_period_s:=0.1",
        "focal_px:=50.0", "frame_id:=davis_left", "ground_frame:=base_footprint",
    ):  # fmt: skip
        args += ["-p", p]
    node = ros_spawn(args)

    batch = scene.moving_bar(T0, 500 * MS)
    stream = [encode_event_array(b) for b in scene.split(batch, T0, 10 * MS)]
    plan = {
        "topic": f"{ns}/events",
        "type": DVS_EVENT_ARRAY,
        "node": f"{ns}/depth_node",
        "ready_when": {"ground_mounting": {"state": "resolved"}},
        "phases": [{"name": "stream", "messages": stream, "period_s": 0.01}],
    }
    plan_path, out_path = tmp_path / "plan.pkl", tmp_path / "result.pkl"
    plan_path.write_bytes(pickle.dumps(plan))
    harness = ros_spawn([sys.executable, HERE / "node_harness.py", plan_path, out_path])
    rc = harness.wait(90.0)
    result = pickle.loads(out_path.read_bytes())
    assert result["error"] is None and rc == 0, f"harness: {result['error']}\n{harness.output()}\n{node.output()}"
    phase = result["phases"][0]

    stats = phase["stats"]
    mounting = stats["ground_mounting"]
    assert (mounting["state"], mounting["tf_messages"], mounting["bad_transforms"]) == ("resolved", 2, 0)
    assert mounting["height_m"] == pytest.approx(1.8 + 0.0) and mounting["pitch_deg"] == pytest.approx(-PITCH_DOWN_DEG)
    assert stats["ground_skipped"] == 0 and stats["ground_scale"] != 1.0

    ground = GroundScaleConfig(camera_height_m=1.8, pitch_deg=-PITCH_DOWN_DEG)
    offline = DepthPipeline(
        DepthEstimator(load_checkpoint(tiny_checkpoint).model),
        events_type=DVS_EVENT_ARRAY,
        camera=CameraSetup(input_focal_px=50.0, input_source="test"),
        ground=ground,
    )
    expected = [offline.infer(w) for raw in stream for w in offline.ingest(raw)]
    assert len(phase["depth"]) == len(expected) == 9
    for got, exp in zip(phase["depth"], expected, strict=True):
        assert got["stamp_ns"] == exp.stamp_ns and got["frame_id"] == "davis_left"
        ok = np.isfinite(got["depth"])
        assert ok.mean() > 0.5
        np.testing.assert_allclose(got["depth"][ok], exp.depth_m[ok], rtol=1e-4)
    assert stats["ground_scale"] == pytest.approx(expected[-1].extras["ground_scale"], rel=1e-4)

    log = node.output()
    assert "ground scale from /tf_static (base_footprint -> davis_left): height 1.800 m, pitch -3.00 deg" in log
    assert "Traceback" not in log
    node.proc.send_signal(signal.SIGTERM)
    assert node.wait(20) == 0, node.output()

"""``ros2 launch e2depth_ros depth.launch.py`` and ``ros2 run e2depth_ros ...`` with the vendored Jazzy tooling.

The tooling is test-only (``../shared/vendor``, installed by ``make setup``'s ``vendor`` step);
without that folder these tests skip.  The launched node is fed and heard by node_harness.py.
"""

from __future__ import annotations

import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

from msg_adapters import DVS_EVENT_ARRAY, encode_event_array

REPO = Path(__file__).resolve().parents[2]
VENDOR = REPO.parent / "shared" / "vendor"
ROS2 = Path(sys.executable).with_name("ros2")
HARNESS = Path(__file__).with_name("node_harness.py")
MS = 1_000_000
T0 = 1_000_000_000
WINDOW_NS = 50 * MS
F, CX, CY = 41.6, 32.0, 24.0  # write_calibration for 64 x 48
#: launch's SIGINT -> SIGTERM escalation waits 5 s by default; a node process spends about 3 s in
#: interpreter teardown (C level: DDS, torch) after a clean shutdown, more on a loaded host
SLOW_EXIT = ("sigterm_timeout:=25",)

pytestmark = [
    pytest.mark.ros,
    pytest.mark.slow,
    pytest.mark.skipif(not VENDOR.is_dir(), reason=f"{VENDOR} is absent: no vendored ros2 launch / ros2 run tooling"),
]


@pytest.fixture(autouse=True)
def _tooling_installed():
    """With ../shared/vendor present, ``make setup`` installs the tooling: its absence is a setup failure."""
    assert ROS2.is_file(), f"{ROS2} missing although {VENDOR} exists: run `make setup` (step vendor)"


def _params_file(tmp_path: Path, **params) -> Path:
    """A params file keyed by the bare node name, as the shipped ones are."""
    lines = ["depth_node:", "  ros__parameters:", *(f"    {k}: {v}" for k, v in params.items())]
    path = tmp_path / "depth_test.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _run_harness(ros_spawn, tmp_path: Path, plan: dict, launch) -> dict:
    plan_path, out_path = tmp_path / "plan.pkl", tmp_path / "result.pkl"
    plan_path.write_bytes(pickle.dumps(plan))
    harness = ros_spawn([sys.executable, HARNESS, plan_path, out_path])
    rc = harness.wait(120)
    result = pickle.loads(out_path.read_bytes())
    assert result["error"] is None and rc == 0, f"harness: {result['error']}\n{harness.output()}\n{launch.output()}"
    return result["phases"][0]


def _stream(scene):
    batch = scene.moving_bar(T0, 300 * MS)
    return batch, [encode_event_array(b) for b in scene.split(batch, T0, 10 * MS)]


def test_launch_lifecycle_autostart_namespace_remap_and_points(ros_spawn, unique_topic, tmp_path, scene,
                                                               tiny_checkpoint, write_calibration):  # fmt: skip
    calib = write_calibration(tmp_path / "tiny_calib.yaml", 64, 48)
    params = _params_file(
        tmp_path, num_threads=1, stats_period_s=0.1, events_type=DVS_EVENT_ARRAY, reliability="reliable",
        max_backlog_windows=16, points_organized="false", points_intensity="true", events_topic="/not/this/one",
    )  # fmt: skip
    ns = unique_topic("launch").rsplit("/", 1)[0]
    launch = ros_spawn([
        ROS2, "launch", "e2depth_ros", "depth.launch.py", "lifecycle:=true", f"params_file:={params}",
        f"namespace:={ns}", f"events_topic:={ns}/events_in", f"camera_info_file:={calib}",
        f"checkpoint:={tiny_checkpoint}", "use_sim_time:=false", "ground_frame:=base_footprint", *SLOW_EXIT,
    ])  # fmt: skip
    batch, messages = _stream(scene)
    plan = {
        "topic": f"{ns}/events_in",
        "type": DVS_EVENT_ARRAY,
        "node": f"{ns}/depth_node",
        "connect_timeout": 90.0,  # a cold numba cache on a loaded host
        "subscribe_points": True,
        "phases": [{"name": "stream", "messages": messages, "period_s": 0.005}],
    }
    phase = _run_harness(ros_spawn, tmp_path, plan, launch)

    # autostart: configured and activated by the launch file; the params file reached the namespaced node
    assert phase["stats"]["lifecycle_state"] == "active" and phase["stats"]["events_type"] == DVS_EVENT_ARRAY
    assert phase["stats"]["model"]["file"] == str(Path(tiny_checkpoint).resolve())
    # ground_frame reached the node: no /tf_static on this graph, so its ground scale waits (and stays off)
    mounting = phase["stats"]["ground_mounting"]
    assert (mounting["source"], mounting["ground_frame"], mounting["state"]) == ("tf", "base_footprint", "waiting")
    assert phase["stats"]["ground_scale"] == 1.0
    stamps = [d["stamp_ns"] for d in phase["depth"]]
    assert stamps == [T0 + (k + 1) * WINDOW_NS for k in range(5)], phase["stats"]
    assert [c["stamp_ns"] for c in phase["camera_info"]] == stamps and phase["camera_info"][0]["k"][0] == F
    # unorganised cloud with intensity: the valid pixels of each depth image, unprojected, in row-major order
    by_stamp = {d["stamp_ns"]: d["depth"] for d in phase["depth"]}
    assert len(phase["points"]) >= 4
    v, u = np.mgrid[0:48, 0:64].astype(np.float64)
    for cloud in phase["points"]:
        depth = by_stamp[cloud["stamp_ns"]].astype(np.float64)
        valid = np.isfinite(depth)
        assert cloud["fields"] == ["x", "y", "z", "intensity"] and cloud["is_dense"]
        assert (cloud["height"], cloud["width"]) == (1, int(valid.sum()))
        pts = cloud["points"]
        np.testing.assert_allclose(pts[:, 2], depth[valid], rtol=1e-6)
        np.testing.assert_allclose(pts[:, 0], ((u - CX) * depth / F)[valid], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(pts[:, 1], ((v - CY) * depth / F)[valid], rtol=1e-5, atol=1e-6)
        sel = (batch.t >= cloud["stamp_ns"] - WINDOW_NS) & (batch.t < cloud["stamp_ns"])
        counts = np.zeros((48, 64))
        np.add.at(counts, (batch.y[sel], batch.x[sel]), 1)
        np.testing.assert_array_equal(pts[:, 3], counts[valid])
    rc = launch.stop(timeout=40)
    assert rc == 0, f"ros2 launch exited {rc}:\n{launch.output()[-4000:]}"
    out = launch.output()
    assert "depth_lifecycle_node" in out and "Traceback" not in out


def test_launch_plain_node_with_sim_time(ros_spawn, unique_topic, tmp_path, scene, tiny_checkpoint):
    params = _params_file(tmp_path, num_threads=1, stats_period_s=0.1, reliability="reliable",
                          max_backlog_windows=16)  # fmt: skip
    ns = unique_topic("plain").rsplit("/", 1)[0]
    launch = ros_spawn([
        ROS2, "launch", "e2depth_ros", "depth.launch.py", f"params_file:={params}", f"namespace:={ns}",
        f"events_topic:={ns}/events", f"checkpoint:={tiny_checkpoint}", "use_sim_time:=true",
        "camera_height_m:=1.5", *SLOW_EXIT,
    ])  # fmt: skip
    _, messages = _stream(scene)
    plan = {"topic": f"{ns}/events", "type": DVS_EVENT_ARRAY, "node": f"{ns}/depth_node", "connect_timeout": 90.0,
            "phases": [{"name": "stream", "messages": messages, "period_s": 0.005}]}  # fmt: skip
    phase = _run_harness(ros_spawn, tmp_path, plan, launch)
    assert [d["stamp_ns"] for d in phase["depth"]] == [T0 + (k + 1) * WINDOW_NS for k in range(5)]
    assert phase["stats"]["lifecycle_state"] == "active" and phase["stats"]["events_type"] == DVS_EVENT_ARRAY
    # camera_height_m reached the node's ground scale; with no focal length it counts every window as skipped
    assert phase["stats"]["ground_skipped"] == phase["stats"]["windows_inferred"] > 0
    # use_sim_time reached the node: with no /clock its ROS time is 0 (stats run on the steady clock)
    assert [d["stamp_ns"] for d in phase["diagnostics"]] == [0]
    rc = launch.stop(timeout=40)
    assert rc == 0, f"ros2 launch exited {rc}:\n{launch.output()[-4000:]}"
    assert "depth_node-1" in launch.output() and "Traceback" not in launch.output()


def test_ros2_run_and_launch_arguments(ros_spawn):
    args = ros_spawn([ROS2, "launch", "e2depth_ros", "depth.launch.py", "--show-args"])
    assert args.wait(60) == 0
    shown = args.output()
    for name in ("params_file", "namespace", "events_topic", "camera_info_topic", "camera_info_file",
                 "use_sim_time", "lifecycle", "autostart", "camera_height_m", "camera_pitch_deg",
                 "ground_frame"):  # fmt: skip
        assert f"'{name}'" in shown, shown
    helped = ros_spawn([ROS2, "run", "e2depth_ros", "depth_lifecycle_node", "--help"])
    assert helped.wait(60) == 0 and "points_organized" in helped.output() and "managed" in helped.output()
    bad = ros_spawn([ROS2, "run", "e2depth_ros", "depth_node", "--ros-args", "-p", "num_bins:=0"])
    assert bad.wait(120) == 2
    errors = [line for line in bad.output().splitlines() if line.startswith("depth_node: error:")]
    assert errors == ["depth_node: error: parameter num_bins = 0 is outside [1, 64]"], bad.output()

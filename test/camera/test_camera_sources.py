"""Where the input focal length comes from, in real processes: a live CameraInfo topic and a calibration
YAML for depth_node, the camera_info topic of a bag for replay."""

from __future__ import annotations

import json
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

from e2depth_ros.camera import CameraSetup, ModelCamera
from e2depth_ros.model import DepthEstimator, E2DepthNet, ModelConfig, load_checkpoint, save_checkpoint
from e2depth_ros.pipeline import DepthPipeline
from msg_adapters import DVS_EVENT_ARRAY, encode_event_array

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NODE_TESTS = Path(__file__).resolve().parents[1] / "node"
sys.path.insert(0, str(NODE_TESTS))
from conftest import moving_bar, split_by_time, write_calibration  # noqa: E402

HARNESS = NODE_TESTS / "node_harness.py"
MS = 1_000_000
T0 = 1_000_000_000
F_SENSOR = 41.6  # write_calibration's f for 64 px
F_MODEL = 20.8  # the checkpoint's training camera: scale 0.5, network grid 32 x 24


@pytest.fixture(scope="module")
def camera_checkpoint(tmp_path_factory) -> Path:
    import torch

    torch.manual_seed(3)
    path = tmp_path_factory.mktemp("ckpt") / "camera.pth"
    save_checkpoint(path, E2DepthNet(ModelConfig(base_num_channels=4)), camera=ModelCamera(F_MODEL, (32, 24)))
    return path


def _stream() -> list[bytes]:
    batch = moving_bar(T0, 600 * MS)
    return [encode_event_array(b) for b in split_by_time(batch, T0, 10 * MS)]


def _offline(checkpoint: Path, stream: list[bytes]) -> list[np.ndarray]:
    loaded = load_checkpoint(checkpoint)
    est = DepthEstimator(loaded.model, camera=loaded.camera)
    pipe = DepthPipeline(
        est, events_type=DVS_EVENT_ARRAY, camera=CameraSetup(model=loaded.camera, input_focal_px=F_SENSOR)
    )
    return [pipe.infer(w).depth_m for raw in stream for w in pipe.ingest(raw)]


def _node(ros_spawn, ns: str, checkpoint: Path, *params: str):
    args = [sys.executable, "-m", "e2depth_ros.node.depth_node", "--ros-args", "-r", f"__ns:={ns}"]
    fixed = [f"checkpoint:={checkpoint}", f"events_topic:={ns}/events", f"events_type:={DVS_EVENT_ARRAY}"]
    for p in ("num_threads:=1", "stats_period_s:=0.1", "reliability:=reliable", "max_backlog_windows:=32", *fixed):
        args += ["-p", p]
    for p in params:
        args += ["-p", p]
    return ros_spawn(args)


def _harness(ros_spawn, tmp_path: Path, plan: dict) -> dict:
    plan_path, out_path = tmp_path / "plan.pkl", tmp_path / "result.pkl"
    plan_path.write_bytes(pickle.dumps(plan))
    harness = ros_spawn([sys.executable, HARNESS, plan_path, out_path])
    rc = harness.wait(90.0)
    result = pickle.loads(out_path.read_bytes())
    assert result["error"] is None and rc == 0, f"harness: {result['error']}\n{harness.output()}"
    return result["phases"][0]


@pytest.mark.parametrize("source", ["topic", "yaml"])
def test_node_maps_events_into_the_checkpoint_camera(source, ros_spawn, unique_topic, tmp_path, camera_checkpoint):
    stream = _stream()
    expected = _offline(camera_checkpoint, stream)
    ns = unique_topic("cam").rsplit("/", 1)[0]
    plan = {"topic": f"{ns}/events", "type": DVS_EVENT_ARRAY, "node": f"{ns}/depth_node", "width": 64, "height": 48,
            "phases": [{"name": "stream", "messages": stream, "period_s": 0.01}]}  # fmt: skip
    if source == "topic":
        node = _node(ros_spawn, ns, camera_checkpoint, f"camera_info_topic:={ns}/camera_info_in")
        plan.update(camera_info_topic=f"{ns}/camera_info_in", camera_k=[F_SENSOR, 0, 32, 0, F_SENSOR, 24, 0, 0, 1])
    else:
        calib = write_calibration(tmp_path / "davis.yaml", 64, 48)
        node = _node(ros_spawn, ns, camera_checkpoint, f"camera_info_file:={calib}")
    phase = _harness(ros_spawn, tmp_path, plan)
    cam = phase["stats"]["camera"]
    assert cam["applied"] and cam["input_focal_px"] == pytest.approx(F_SENSOR)
    assert cam["canonical_focal_px"] == F_MODEL and cam["network_resolution"] == [32, 24]
    assert cam["input_focal_source"] == (
        f"camera_info {ns}/camera_info_in" if source == "topic" else "camera_info_file"
    )
    assert "camera" not in phase["stats"]["resets_by_reason"]  # the focal length was known before the first window
    got = [d["depth"] for d in phase["depth"]]
    assert len(got) == len(expected) == 11 and all(g.shape == (48, 64) for g in got)  # the sensor size
    for g, e in zip(got, expected, strict=True):
        ok = np.isfinite(g)
        np.testing.assert_allclose(g[ok], e[ok], rtol=1e-4)
    assert "canonical camera: input f = 41.6 px" in node.output()
    assert node.stop() == 0


def test_replay_reads_the_focal_length_from_the_bags_camera_info(tmp_path, camera_checkpoint) -> None:
    import subprocess

    from e2depth_ros.sim.bag_writer import write_bag

    batch = moving_bar(T0, 600 * MS)
    stamps = T0 + np.arange(1, 12) * 50 * MS
    depth = np.full((stamps.size, 48, 64), 10.0, np.float32)
    meta = {"fx": F_SENSOR, "fy": F_SENSOR, "cx": 32.0, "cy": 24.0, "width": 64, "height": 48}
    write_bag(tmp_path / "bag", batch, depth, stamps, meta, np.random.default_rng(0))
    replay = [sys.executable, "-m", "e2depth_ros.replay.cli"]
    cmd = [*replay, str(tmp_path / "bag"), "--checkpoint", str(camera_checkpoint),
           "--output", str(tmp_path / "r.json"), "--threads", "1"]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    cam = json.loads((tmp_path / "r.json").read_text())["camera"]
    assert cam["applied"] and cam["input_focal_px"] == pytest.approx(F_SENSOR)
    assert cam["input_focal_source"] == "bag /davis/left/camera_info" and cam["network_resolution"] == [32, 24]
    assert "canonical transform" in out.stdout
    off = subprocess.run([*cmd, "--canonical-camera", "off", "--output", str(tmp_path / "off.json")],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert off.returncode == 0 and not json.loads((tmp_path / "off.json").read_text())["camera"]["applied"]
    given = subprocess.run([*cmd, "--focal-px", "83.2", "--output", str(tmp_path / "f.json")],
                           capture_output=True, text=True, timeout=120)  # fmt: skip
    cam = json.loads((tmp_path / "f.json").read_text())["camera"]
    assert given.returncode == 0 and cam["input_focal_source"] == "--focal-px" and cam["scale"] == pytest.approx(0.25)
    fixed = subprocess.run([*cmd, "--sync", "fixed", "--output", str(tmp_path / "x.json")],
                           capture_output=True, text=True, timeout=120)  # fmt: skip
    doc = json.loads((tmp_path / "x.json").read_text())
    assert fixed.returncode == 0 and doc["sync"] == "fixed" and doc["camera"]["applied"] and doc["frames_scored"] > 0

"""depth_lifecycle_node as a real process, driven through its lifecycle_msgs services by another process.

The driver (lifecycle_driver.py) plays a system manager: a configure that fails on a corrupt
checkpoint, a re-configure with a good one, activate / deactivate / activate with event
streams in between, cleanup, a configure with another checkpoint, shutdown.  The node
also publishes ``~/points`` once the driver subscribes, checked here against the
unprojection of the depth image it came with.
"""

from __future__ import annotations

import pickle
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from diagnostic_msgs.msg import DiagnosticStatus

from e2depth_ros.model import E2DepthNet, ModelConfig, load_checkpoint, save_checkpoint
from msg_adapters import DVS_EVENT_ARRAY, encode_event_array

pytestmark = [pytest.mark.ros, pytest.mark.slow]

DRIVER = Path(__file__).with_name("lifecycle_driver.py")
NODE = [sys.executable, "-m", "e2depth_ros.node.depth_lifecycle_node"]
MS = 1_000_000
T0 = 1_000_000_000
WINDOW_NS = 50 * MS
F, CX, CY = 41.6, 32.0, 24.0  # write_calibration for 64 x 48


def _stream(scene, t0: int, duration_ms: int, seed: int):
    batch = scene.moving_bar(t0, duration_ms * MS, seed=seed)
    return batch, [encode_event_array(b) for b in scene.split(batch, t0, 10 * MS)]


def _steps(result: dict) -> dict:
    return {s["step"]: s for s in result["steps"]}


def test_lifecycle_transitions_through_services(ros_spawn, unique_topic, tmp_path, scene, tiny_checkpoint,
                                                write_calibration):  # fmt: skip
    corrupt = tmp_path / "corrupt.pth.tar"
    corrupt.write_bytes(b"not a checkpoint")
    torch.manual_seed(11)
    other = tmp_path / "other.pth.tar"
    save_checkpoint(other, E2DepthNet(ModelConfig(base_num_channels=4)), meta={"purpose": "re-configure"})
    calib = write_calibration(tmp_path / "tiny.yaml", 64, 48)

    # streams: inactive (not subscribed), active (fresh: 5 windows), points (continues: 6), deactivated
    # (not subscribed), reactivated (fresh after the deactivate reset: 5)
    batches, streams = [], []
    for k, (start_ms, n_windows) in enumerate([(0, 0), (300, 5), (600, 6), (900, 0), (1200, 5)]):
        batch, messages = _stream(scene, T0 + start_ms * MS, 300, seed=k)
        batches.append(batch)
        streams.append((messages, n_windows))

    ns = unique_topic("lifecycle").rsplit("/", 1)[0]
    node = ros_spawn([
        *NODE, "--ros-args", "-r", f"__ns:={ns}", "-p", f"checkpoint:={corrupt}", "-p", "num_threads:=1",
        "-p", "stats_period_s:=0.1", "-p", f"events_topic:={ns}/events", "-p", f"events_type:={DVS_EVENT_ARRAY}",
        "-p", "reliability:=reliable", "-p", "max_backlog_windows:=16", "-p", f"camera_info_file:={calib}",
        "-p", "points_intensity:=true", "-p", "width:=64", "-p", "height:=48",
    ])  # fmt: skip
    plan = {
        "node": f"{ns}/depth_node",
        "topic": f"{ns}/events",
        "checkpoint": str(tiny_checkpoint),
        "other_checkpoint": str(other),
        "streams": streams,
    }
    plan_path, out_path = tmp_path / "plan.pkl", tmp_path / "out.pkl"
    plan_path.write_bytes(pickle.dumps(plan))
    driver = ros_spawn([sys.executable, DRIVER, plan_path, out_path])
    rc = driver.wait(240)
    result = pickle.loads(out_path.read_bytes())
    assert result["error"] is None and rc == 0, f"{result['error']}\n{driver.output()}\n{node.output()}"
    s = _steps(result)

    # unconfigured at start; ~/stats is published in every state and says so
    assert s["start"]["state"] == "unconfigured"
    assert s["start"]["stats"]["lifecycle_state"] == "unconfigured" and s["start"]["stats"]["model"] == {}

    # a corrupt checkpoint fails configure: still unconfigured, the reason in ~/stats and /diagnostics
    bad = s["configure bad"]
    assert (bad["success"], bad["state"]) == (False, "unconfigured")
    assert "corrupt.pth.tar" in bad["stats"]["configure_error"]
    assert bad["diagnostic"]["level"] == int.from_bytes(DiagnosticStatus.ERROR)
    assert bad["diagnostic"]["message"].startswith("configure failed") and "corrupt" in bad["diagnostic"]["message"]

    # re-configure with a good checkpoint (set while unconfigured): inactive, the model's identity published
    assert s["set checkpoint"]["success"]
    good = s["configure"]
    assert (good["success"], good["state"]) == (True, "inactive")
    model = good["stats"]["model"]
    assert model["file"] == str(Path(tiny_checkpoint).resolve())
    assert model["weights_sha256"] == load_checkpoint(tiny_checkpoint).sha256
    assert model["precision"] == "fp32" and model["device"] == "cpu" and model["canonical_focal_px"] is None
    assert good["stats"]["configure_error"] == "" and good["stats"]["lifecycle_state"] == "inactive"
    # structural parameters are frozen once configured; publish_color stays a run-time switch
    assert not s["set window_ms"]["success"] and "unconfigured" in s["set window_ms"]["reason"]
    assert s["set publish_color"]["success"]

    # inactive: no subscription, nothing published
    inactive = s["inactive stream"]
    assert not inactive["connected"] and inactive["depth"] == [] and inactive["stats"].get("messages", 0) == 0

    # active: one depth image per window; no ~/points subscriber, so no cloud was computed
    assert s["activate"]["success"] and s["activate"]["state"] == "active"
    active = s["active stream"]
    stamps = [d["stamp_ns"] for d in active["depth"]]
    assert stamps == [T0 + 300 * MS + (k + 1) * WINDOW_NS for k in range(5)], active["stats"]
    assert active["stats"]["published"] == 5 and active["stats"]["points_published"] == 0
    assert active["stats"]["lifecycle_state"] == "active"

    # with a subscriber: one organised cloud per depth image, = the unprojection of that image
    pts = s["points stream"]
    assert len(pts["points"]) == len(pts["depth"]) == 6 and pts["stats"]["points_published"] == 6
    by_stamp = {d["stamp_ns"]: d["depth"] for d in pts["depth"]}
    v, u = np.mgrid[0:48, 0:64].astype(np.float64)
    for cloud in pts["points"]:
        assert (cloud["height"], cloud["width"], cloud["point_step"], cloud["row_step"]) == (48, 64, 16, 64 * 16)
        assert cloud["fields"] == [("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1), ("intensity", 12, 7, 1)]
        xyzi = np.frombuffer(cloud["data"], "<f4").reshape(48, 64, 4)
        z = by_stamp[cloud["stamp_ns"]].astype(np.float64)
        np.testing.assert_allclose(xyzi[..., 2], z, rtol=1e-6)
        np.testing.assert_allclose(xyzi[..., 0], (u - CX) * z / F, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(xyzi[..., 1], (v - CY) * z / F, rtol=1e-5, atol=1e-6)
        batch = batches[2] if cloud["stamp_ns"] > T0 + 600 * MS else batches[1]
        sel = (batch.t >= cloud["stamp_ns"] - WINDOW_NS) & (batch.t < cloud["stamp_ns"])
        counts = np.zeros((48, 64))
        np.add.at(counts, (batch.y[sel], batch.x[sel]), 1)
        np.testing.assert_array_equal(xyzi[..., 3], counts)
        assert cloud["is_dense"] == bool(np.isfinite(z).all())

    # deactivate keeps the model, unsubscribes; /diagnostics says inactive (OK)
    off = s["deactivate"]
    assert (off["success"], off["state"]) == (True, "inactive")
    assert off["diagnostic"]["level"] == int.from_bytes(DiagnosticStatus.OK)
    assert "inactive" in off["diagnostic"]["message"]
    deact = s["deactivated stream"]
    assert not deact["connected"] and deact["depth"] == []
    assert deact["stats"]["model"]["weights_sha256"] == model["weights_sha256"]

    # activate again: the stream restarts with a fresh recurrent state (a requested reset)
    again = s["reactivated stream"]
    assert [d["stamp_ns"] for d in again["depth"]] == [T0 + 1200 * MS + (k + 1) * WINDOW_NS for k in range(5)]
    assert again["stats"]["resets_by_reason"] == {"requested": 1}

    # cleanup releases the model; configure with another checkpoint; shutdown finalizes
    assert s["deactivate again"]["success"]
    clean = s["cleanup"]
    assert (clean["success"], clean["state"]) == (True, "unconfigured") and clean["stats"]["model"] == {}
    assert s["set checkpoint"]["success"]
    second = s["configure other"]
    assert (second["success"], second["state"]) == (True, "inactive")
    assert second["stats"]["model"]["weights_sha256"] == load_checkpoint(other).sha256 != model["weights_sha256"]
    assert (s["shutdown"]["success"], s["shutdown"]["state"]) == (True, "finalized")

    log = node.output()
    assert "configure failed, staying unconfigured" in log and "Traceback" not in log
    assert node.stop(timeout=30) == 0, node.output()

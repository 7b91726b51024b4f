"""``e2depth replay`` on a bag written by the simulator: both sync modes score against its exact depth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from e2depth_ros.evaluation.bag import GroundTruthBag


@pytest.fixture(scope="module")
def sim_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from e2depth_ros.sim.cli import main as simulate

    root = tmp_path_factory.mktemp("simbag")
    assert simulate(["--out", str(root), "--fixture", "--sequences", "1", "--seed", "5", "--format", "both"]) == 0
    bag = sorted(root.glob("**/metadata.yaml"))[0].parent
    shard = sorted(p.parent for p in root.glob("**/events.npz"))[0]
    return bag, shard


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from e2depth_ros.model import E2DepthNet, ModelConfig, save_checkpoint

    torch.manual_seed(1)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(path, E2DepthNet(ModelConfig(base_num_channels=4)))
    return path


def test_bag_depth_equals_the_shards(sim_bag) -> None:
    from e2depth_ros.sim.shards import load_sequence

    bag, shard = sim_bag
    seq = load_sequence(shard)
    with GroundTruthBag(bag) as reader:
        frames = list(reader.depth_frames())
    np.testing.assert_array_equal([f.stamp_ns for f in frames], seq.stamps_ns)
    np.testing.assert_array_equal(np.stack([f.depth_m for f in frames]), seq.depth_m)


@pytest.mark.parametrize("sync", ["frames", "fixed"])
def test_replay_cli_on_a_simulated_bag(sim_bag, checkpoint: Path, tmp_path: Path, sync: str) -> None:
    from e2depth_ros.replay.cli import main

    out = tmp_path / "result.json"
    pairs = tmp_path / "pairs.npz"
    args = [str(sim_bag[0]), "--checkpoint", str(checkpoint), "--sync", sync, "--output", str(out)]
    assert main([*args, "--save-predictions", str(pairs), "--quiet"]) == 0
    doc = json.loads(out.read_text())
    assert doc["events_type"] == "dvs_msgs/msg/EventArray" and doc["decode_errors"] == 0
    assert doc["frames_scored"] >= doc["gt_frames"] - 1 > 0
    limit = 0.0 if sync == "frames" else 25.0
    assert doc["max_abs_offset_ms"] <= limit
    saved = np.load(pairs)
    assert np.all(np.abs(saved["pred_stamps_ns"] - saved["gt_stamps_ns"]) <= limit * 1e6)
    assert saved["pred_m"].shape == saved["gt_m"].shape and saved["pred_m"].shape[0] == doc["frames_scored"]
    assert np.isfinite(doc["metrics"]["metric"]["all"]["abs_rel"])


def _close(a, b, rel: float) -> bool:
    """Nested JSON values equal, floats within ``rel``."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k], rel) for k in a)
    if isinstance(a, float) and isinstance(b, float):
        return a == pytest.approx(b, rel=rel, nan_ok=True)
    return a == b


def test_replay_takes_the_ground_scale_from_the_bags_tf_static(
    sim_bag, checkpoint: Path, tmp_path: Path, capsys
) -> None:
    """The simulator latches the mounting on /tf_static; ``--ground-frame`` reads it back to the recorded one."""
    from e2depth_ros.camera_mounting import TfMounting, mounting_from_pose
    from e2depth_ros.replay.cli import main
    from e2depth_ros.sim.bag_writer import make_typestore, mounting_transforms
    from e2depth_ros.sim.shards import load_sequence

    bag, shard = sim_bag
    meta = load_sequence(shard).meta
    height, pitch = meta["camera_height_m"], meta["camera_pitch_bias_deg"]
    with GroundTruthBag(bag) as reader:
        (message,) = reader.static_transforms()
    tracker = TfMounting("base_footprint", "davis_left_optical")
    tracker.add_message(message)
    assert tracker.config.camera_height_m == pytest.approx(height) and tracker.config.pitch_deg == pytest.approx(pitch)
    assert mounting_from_pose(*tracker._tree.pose("base_footprint", "davis_left_optical")).roll_deg == pytest.approx(0)
    for pitch_deg in (-3.5, 2.0):  # the fixture's camera is level: the writer's joints, tilted either way
        tilted = TfMounting("base_footprint", "cam")
        tilted.add_message(mounting_transforms(make_typestore(), 0, 1.7, pitch_deg, "cam"))
        assert (tilted.config.camera_height_m, tilted.config.pitch_deg) == (
            pytest.approx(1.7),
            pytest.approx(pitch_deg),
        )

    def run(name: str, *extra: str) -> dict:
        out = tmp_path / f"{name}.json"
        assert main([str(bag), "--checkpoint", str(checkpoint), "--output", str(out), "--quiet", *extra]) == 0
        return json.loads(out.read_text())

    given = run("given", "--camera-height-m", repr(height), "--camera-pitch-deg", repr(pitch))
    from_tf = run("tf", "--ground-frame", "base_footprint")
    mounting = from_tf["ground_scale"].pop("mounting")
    assert (mounting["state"], mounting["camera_frame"]) == ("resolved", "davis_left_optical")
    assert _close(from_tf["ground_scale"], given["ground_scale"], 1e-9)
    assert _close(from_tf["metrics"], given["metrics"], 1e-6)
    assert not _close(from_tf["metrics"], run("plain")["metrics"], 1e-3)  # the stage did run

    args = [str(bag), "--checkpoint", str(checkpoint), "--quiet"]
    capsys.readouterr()
    assert main([*args, "--ground-frame", "map"]) == 1
    assert "no transform connects 'map' and 'davis_left_optical'" in capsys.readouterr().err
    assert main([*args, "--ground-frame", "base_footprint", "--camera-height-m", "1.5"]) == 1
    assert "leave out --camera-height-m" in capsys.readouterr().err
    assert main([str(shard), "--checkpoint", str(checkpoint), "--quiet", "--ground-frame", "base_footprint"]) == 1
    assert "has no /tf_static messages" in capsys.readouterr().err

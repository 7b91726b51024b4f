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

"""``e2depth train`` end to end on simulator fixture shards and a simulator bag (tiny model, few steps)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from e2depth_ros.model import load_checkpoint

FIXTURE_CKPT = Path(__file__).resolve().parents[1] / "data" / "official_fixture" / "official_full.pth.tar"


@pytest.fixture(scope="module")
def sim_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from e2depth_ros.sim.cli import main as simulate

    root = tmp_path_factory.mktemp("sim")
    assert simulate(["--out", str(root), "--fixture", "--sequences", "3", "--seed", "11", "--format", "both"]) == 0
    return root


def _args(sim_root: Path, out: Path, *extra: str) -> list[str]:
    return [
        "--data", str(sim_root), "--out", str(out), "--steps", "3", "--seq-len", "3", "--batch", "2",
        "--crop", "32", "--scale", "1", "--base-channels", "4", "--log-every", "1", "--val-frames", "4", *extra,
    ]  # fmt: skip


def test_train_cli_on_shards_writes_checkpoint_with_provenance(sim_root: Path, tmp_path: Path, capsys) -> None:
    from e2depth_ros.train.cli import main

    assert main(_args(sim_root, tmp_path / "run", "--si-lambda", "0.5", "--supervise-from-motion")) == 0
    assert "trained 3 steps" in capsys.readouterr().out
    loaded = load_checkpoint(tmp_path / "run" / "last.pt")
    meta = loaded.meta
    assert meta["steps"] == 3 and meta["train_config"]["si_lambda"] == 0.5
    assert meta["data"]["supervise_from_motion"] is True
    assert meta["data"]["train"] and meta["data"]["val"]  # the val/ split was found and used
    assert str(sim_root) in meta["data"]["dataset_json_sha256"]
    assert meta["metrics"]["metric"]["all"]["frames"] > 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["steps"] == 3 and summary["validation"]["frames"] > 0
    # resume continues the step count and keeps the architecture
    resumed = tmp_path / "run2"
    assert main([*_args(sim_root, resumed), "--resume", str(tmp_path / "run" / "last.pt")]) == 0
    assert load_checkpoint(resumed / "last.pt").meta["steps"] == 6


def test_train_cli_from_a_bag_with_official_init(sim_root: Path, tmp_path: Path) -> None:
    from e2depth_ros.train.cli import main

    bags = sorted(sim_root.glob("**/metadata.yaml"))
    assert bags, "the simulator wrote no mcap bag"
    bag = bags[0].parent
    args = _args(sim_root, tmp_path / "bagrun", "--init", str(FIXTURE_CKPT), "--val-data", str(bag))
    args[1] = str(bag)  # --data BAG
    assert main(args) == 0
    meta = load_checkpoint(tmp_path / "bagrun" / "last.pt").meta
    assert meta["init"]["layout"] == "official_full"
    assert meta["data"]["train"] == [str(bag)] and meta["data"]["val"] == [str(bag)]


def test_train_cli_errors_are_one_line(tmp_path: Path, capsys) -> None:
    from e2depth_ros.train.cli import main

    assert main(["--data", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("e2depth train: error:") and "missing" in err and len(err.splitlines()) == 1


def test_train_maps_every_recording_into_the_training_camera(sim_root: Path, tmp_path: Path) -> None:
    from e2depth_ros.camera import CameraSetup, ModelCamera
    from e2depth_ros.train.cli import main, source_focals
    from e2depth_ros.train.data import load_shard_sequences

    focals = source_focals([sim_root], "train", camera_info_topic="/davis/left/camera_info")
    assert len(focals) == 1 and 30.0 < focals[0] < 45.0  # the fixture's f ~ U(190, 230) * 64 / 346
    target = 0.5 * focals[0]
    setup = CameraSetup(model=ModelCamera(target))
    (seq,) = load_shard_sequences(sim_root, "train", camera=setup)
    assert seq.voxels.shape[-2:] == seq.depth_m.shape[-2:] == (24, 32)  # half of 64 x 48
    assert seq.meta["camera"]["applied"] and seq.meta["camera"]["input_focal_source"] == "simulator meta.json"
    valid = np.isfinite(seq.depth_m)
    assert valid.mean() > 0.5 and np.nanmax(seq.depth_m) <= 80.0 + 1e-3  # resampled in log depth

    assert main([*_args(sim_root, tmp_path / "cam", "--crop", "16"), "--canonical-focal-px", str(target)]) == 0
    camera = load_checkpoint(tmp_path / "cam" / "last.pt").camera
    assert camera.canonical_focal_px == pytest.approx(target) and camera.sensor == (32, 24)
    assert main(_args(sim_root, tmp_path / "median")) == 0  # no setting: the data's median focal length
    assert load_checkpoint(tmp_path / "median" / "last.pt").camera.canonical_focal_px == pytest.approx(focals[0])


def test_torchrun_two_ranks_resume_a_one_process_run(sim_root: Path, tmp_path: Path) -> None:
    """``torchrun -m e2depth_ros.train``: 1 process x batch 2 for 3 steps, then 2 ranks x batch 1 for 3 more."""
    import torch

    from e2depth_ros.train.cli import main

    assert main(_args(sim_root, tmp_path / "one")) == 0
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    args = _args(sim_root, tmp_path / "two", "--batch", "1", "--resume", str(tmp_path / "one" / "last.pt"))
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
           "--master_port", str(port), "-m", "e2depth_ros.train", *args]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("trained 6 steps") == 1  # rank 0 alone reports
    meta = load_checkpoint(tmp_path / "two" / "last.pt").meta
    assert meta["steps"] == 6 and meta["data"]["world_size"] == 2
    side = torch.load(tmp_path / "two" / "last.pt.optim", weights_only=True)
    assert side["data"]["world_size"] == 2 and side["data"]["global_batch"] == 2
    rows = (tmp_path / "two" / "metrics.csv").read_text().splitlines()
    assert [r.split(",")[:2] for r in rows[1:4]] == [["train", "4"], ["train", "5"], ["train", "6"]]


def test_data_share_weights_each_data_path_and_is_kept_with_the_run(
    sim_root: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    import torch

    from e2depth_ros.sim.cli import main as simulate
    from e2depth_ros.train.cli import main

    other = tmp_path / "other"
    assert simulate(["--out", str(other), "--fixture", "--sequences", "2", "--seed", "12", "--format", "shards"]) == 0
    two = [*_args(sim_root, tmp_path / "mix"), "--data", str(sim_root), str(other)]
    assert main([*two, "--data-share", "1"]) == 1  # one weight for two paths: refused before any data is read
    with caplog.at_level("INFO", logger="e2depth.train"):
        assert main([*two, "--data-share", "3", "1"]) == 0
    assert f"data share of {sim_root}: share 0.750" in caplog.text and f"{other}: share 0.250" in caplog.text
    meta = load_checkpoint(tmp_path / "mix" / "last.pt").meta
    assert meta["data"]["data_share"] == {str(sim_root): 0.75, str(other): 0.25}
    assert torch.load(tmp_path / "mix" / "last.pt.optim", weights_only=True)["data"]["shares"] == [0.75, 0.25]
    # other shares on resume: the saved position belongs to another order, so a new epoch starts
    caplog.clear()
    with caplog.at_level("WARNING"):
        args = [*two, "--data-share", "1", "1", "--resume", str(tmp_path / "mix" / "last.pt")]
        args[args.index("--out") + 1] = str(tmp_path / "mix2")
        assert main(args) == 0
    assert "the data shares are [0.5, 0.5], the checkpoint's were [0.75, 0.25]: starting epoch 1 afresh" in caplog.text

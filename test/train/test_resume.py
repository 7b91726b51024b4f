"""Resuming: sidecars written before the resumable format, and a checkpoint/sidecar pair torn apart by a kill."""

from __future__ import annotations

import runpy
from pathlib import Path

import pytest
import torch

from e2depth_ros.errors import ConfigError
from e2depth_ros.model import E2DepthNet, ModelConfig, load_checkpoint
from e2depth_ros.train.sampling import DataPosition
from e2depth_ros.train.trainer import Trainer

WORKER = runpy.run_path(str(Path(__file__).with_name("ddp_worker.py")))


def _trained(tmp_path: Path, steps: int = 2) -> Path:
    torch.manual_seed(0)
    trainer = Trainer(E2DepthNet(ModelConfig(base_num_channels=4)), WORKER["config"](2, steps), out_dir=tmp_path)
    trainer.fit(WORKER["dataset"]())
    return tmp_path / "last.pt"


def test_a_sidecar_of_the_previous_format_still_resumes(tmp_path: Path) -> None:
    ckpt = _trained(tmp_path)
    side = ckpt.with_name(ckpt.name + ".optim")
    new = torch.load(side, weights_only=True)
    assert {"scaler", "rng", "data", "weights_sha256"} <= set(new) and new["data"]["slot"] == 4
    torch.save({"optimizer": new["optimizer"], "step": 2}, side)  # what the code before the cache wrote
    trainer = Trainer(load_checkpoint(ckpt).model, WORKER["config"](2, 1), out_dir=tmp_path / "resumed")
    assert trainer.load_optimizer(ckpt) and trainer.step == 2
    summary = trainer.fit(WORKER["dataset"]())
    assert summary["steps"] == 3
    assert trainer.position == DataPosition(0, 4)  # where a sampler stands after 2 batches of 2
    assert load_checkpoint(tmp_path / "resumed" / "last.pt").meta["steps"] == 3


def test_a_sidecar_of_other_weights_is_refused(tmp_path: Path) -> None:
    ckpt = _trained(tmp_path)
    other = E2DepthNet(ModelConfig(base_num_channels=4))  # not the checkpoint's weights
    trainer = Trainer(other, WORKER["config"](2, 1))
    with pytest.raises(ConfigError, match="belongs to other weights"):
        trainer.load_optimizer(ckpt)

"""Mixed precision: the choice by device and CPU features, and a bf16 autocast step close to fp32."""

from __future__ import annotations

import runpy
from pathlib import Path

import pytest
import torch

from e2depth_ros.errors import ConfigError
from e2depth_ros.model import E2DepthNet, ModelConfig
from e2depth_ros.model.precision import cpu_has_native_bf16
from e2depth_ros.train.amp import resolve_amp
from e2depth_ros.train.trainer import Trainer

WORKER = runpy.run_path(str(Path(__file__).with_name("ddp_worker.py")))
CPU = torch.device("cpu")


def test_auto_uses_bf16_only_where_the_cpu_runs_it_natively() -> None:
    assert resolve_amp("auto", CPU) == ("bf16" if cpu_has_native_bf16() else "off")
    assert resolve_amp("bf16", CPU) == "bf16" and resolve_amp("off", CPU) == "off"
    with pytest.raises(ConfigError, match="fp16 needs a CUDA device"):
        resolve_amp("fp16", CPU)


def test_a_bf16_step_runs_in_bf16_and_stays_close_to_fp32() -> None:
    ds = WORKER["dataset"]()
    batch = {k: torch.stack([ds[i][k] for i in (0, 5)]) for k in ("voxels", "target")}
    out = {}
    for amp in ("off", "bf16"):
        torch.manual_seed(0)
        config = WORKER["config"](2, 1)
        config.amp = amp
        trainer = Trainer(E2DepthNet(ModelConfig(base_num_channels=4)), config)
        with trainer.amp.autocast():
            pred, _ = trainer.model(batch["voxels"][:, 0])
        out[amp] = (
            pred.dtype,
            trainer.train_step(batch)["loss"],
            torch.cat([p.reshape(-1) for p in trainer.model.parameters()]),
        )
    assert out["off"][0] == torch.float32 and out["bf16"][0] == torch.bfloat16
    assert out["bf16"][1] != out["off"][1] and out["bf16"][1] == pytest.approx(out["off"][1], rel=0.05)
    assert all(p.dtype == torch.float32 for p in out["bf16"][2:])  # weights stay fp32
    torch.testing.assert_close(out["bf16"][2], out["off"][2], rtol=0, atol=5e-3)  # one Adam step of lr 2e-3

"""``e2depth widen``: a k-times wider network that computes the same depth, and whose copies can diverge."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from e2depth_ros.camera import ModelCamera
from e2depth_ros.errors import ConfigError
from e2depth_ros.model import E2DepthNet, ModelConfig
from e2depth_ros.model.checkpoint import load_checkpoint, save_checkpoint
from e2depth_ros.train.widen import main, widen_model

SMALL = ModelConfig(base_num_channels=4, num_encoders=3, num_residual_blocks=2)
CAMERA = ModelCamera(64.0, (104, 80), "test")


def _trained_like(config: ModelConfig = SMALL, seed: int = 0) -> E2DepthNet:
    """A network with non-zero biases everywhere (fresh ones are too symmetric to catch a wrong index)."""
    torch.manual_seed(seed)
    model = E2DepthNet(config)
    with torch.no_grad():
        for name, value in model.named_parameters():
            if name.endswith("bias"):
                value.uniform_(-0.3, 0.3)
    return model.eval()


def _run(model: E2DepthNet, frames: list[torch.Tensor]) -> list[torch.Tensor]:
    states, out = None, []
    with torch.no_grad():
        for x in frames:
            y, states = model(x, states)
            out.append(y)
    return out


@pytest.mark.parametrize("factor", [2, 3])
def test_the_wide_network_computes_the_narrow_ones_depth_across_recurrent_steps(factor: int) -> None:
    narrow = _trained_like()
    wide = widen_model(narrow, factor, seed=5)
    assert wide.config == dataclasses.replace(SMALL, base_num_channels=4 * factor)
    gen = torch.Generator().manual_seed(1)
    frames = [torch.randn(2, 5, 32, 40, generator=gen) for _ in range(6)]
    for a, b in zip(_run(narrow, frames), _run(wide, frames), strict=True):
        torch.testing.assert_close(b, a, rtol=0, atol=2e-6)
    assert not narrow.training and not wide.training


def test_copies_carry_unequal_shares_so_one_gradient_step_sets_them_apart() -> None:
    narrow = _trained_like()
    wide = widen_model(narrow, 2, seed=5)
    gates = wide.unetrecurrent.encoders[0].recurrent_block.Gates.weight  # reads [x | h], 8 + 8 narrow channels
    narrow_gates = narrow.unetrecurrent.encoders[0].recurrent_block.Gates.weight
    first, second = gates[:, :8], gates[:, 8:16]  # the two copies of x
    assert not torch.allclose(first, second), "shares are random, not halves"
    for rows in (slice(0, 8), slice(8, 16)):  # both copies of the input gate's first block
        torch.testing.assert_close(first[rows] + second[rows], narrow_gates[:8, :8])

    wide.train()
    y, _ = wide(torch.randn(1, 5, 32, 32, generator=torch.Generator().manual_seed(2)))
    y.mean().backward()
    head = wide.unetrecurrent.head.conv2d.weight.grad  # 8 output channels: two copies of each narrow one
    assert not torch.allclose(head[:4], head[4:]), "the copies' gradients must differ"


def test_equal_shares_are_available_and_keep_the_copies_identical() -> None:
    wide = widen_model(_trained_like(), 2, spread=0.0)
    gates = wide.unetrecurrent.encoders[0].recurrent_block.Gates.weight
    torch.testing.assert_close(gates[:, :8], gates[:, 8:16])


@pytest.mark.parametrize(
    ("change", "factor", "spread", "match"),
    [
        ({}, 1, 0.5, "factor"),
        ({}, 2, 1.0, "spread"),
        ({"skip_type": "concat"}, 2, 0.5, "summed skips"),
        ({"recurrent_block_type": "convgru"}, 2, 0.5, "ConvLSTM"),
        ({"norm": "BN"}, 2, 0.5, "normalisation"),
        ({"use_upsample_conv": False}, 2, 0.5, "upsample-conv"),
    ],
)
def test_unsupported_requests_are_refused(change: dict, factor: int, spread: float, match: str) -> None:
    model = E2DepthNet(dataclasses.replace(SMALL, **change))
    with pytest.raises(ConfigError, match=match):
        widen_model(model, factor, spread=spread)


def test_the_cli_writes_a_loadable_wider_checkpoint_with_camera_and_provenance(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src, out = tmp_path / "narrow.pt", tmp_path / "wide.pt"
    sha = save_checkpoint(src, _trained_like(), camera=CAMERA)
    assert main([str(src), "--out", str(out), "--seed", "3"]) == 0
    wide = load_checkpoint(out)
    assert wide.config.base_num_channels == 8
    assert wide.camera == load_checkpoint(src).camera
    assert wide.meta["widened_from"] == {
        "path": str(src),
        "weights_sha256": sha,
        "base_num_channels": 4,
        "factor": 2,
        "spread": 0.5,
        "seed": 3,
    }
    assert "base 8" in capsys.readouterr().out
    assert main([str(tmp_path / "missing.pt"), "--out", str(tmp_path / "x.pt")]) == 1
    assert "e2depth widen:" in capsys.readouterr().err

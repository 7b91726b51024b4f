"""E2DepthNet: official parameter names/shapes, shapes, recurrence, configuration variants."""

from __future__ import annotations

import pytest
import torch

from e2depth_ros.errors import ConfigError
from e2depth_ros.model import E2DepthNet, ModelConfig

SMALL = ModelConfig(base_num_channels=4)

# The official mixed-config state dict (spec section 2): key suffix -> shape.
OFFICIAL_SHAPES = {
    "head.conv2d.weight": (32, 5, 5, 5),
    "encoders.0.conv.conv2d.weight": (64, 32, 5, 5),
    "encoders.0.recurrent_block.Gates.weight": (256, 128, 3, 3),
    "encoders.1.conv.conv2d.weight": (128, 64, 5, 5),
    "encoders.1.recurrent_block.Gates.weight": (512, 256, 3, 3),
    "encoders.2.conv.conv2d.weight": (256, 128, 5, 5),
    "encoders.2.recurrent_block.Gates.weight": (1024, 512, 3, 3),
    "resblocks.0.conv1.weight": (256, 256, 3, 3),
    "resblocks.1.conv2.weight": (256, 256, 3, 3),
    "decoders.0.conv2d.weight": (128, 256, 5, 5),
    "decoders.1.conv2d.weight": (64, 128, 5, 5),
    "decoders.2.conv2d.weight": (32, 64, 5, 5),
    "pred.conv2d.weight": (1, 32, 1, 1),
    "pred.conv2d.bias": (1,),
}


def test_default_network_has_the_official_state_dict():
    state = E2DepthNet().state_dict()
    assert len(state) == 30
    assert sum(v.numel() for v in state.values()) == 10_710_401
    assert all(k.startswith("unetrecurrent.") for k in state)
    for suffix, shape in OFFICIAL_SHAPES.items():
        assert tuple(state[f"unetrecurrent.{suffix}"].shape) == shape, suffix


def test_output_shape_range_and_state_shapes():
    torch.manual_seed(0)
    net = E2DepthNet(SMALL).eval()
    x = torch.randn(2, 5, 32, 48)
    with torch.no_grad():
        out, states = net(x, None)
    assert out.shape == (2, 1, 32, 48)
    assert bool(((out > 0) & (out < 1)).all())
    assert [tuple(h.shape) for h, _ in states] == [(2, 8, 16, 24), (2, 16, 8, 12), (2, 32, 4, 6)]
    assert [tuple(c.shape) for _, c in states] == [(2, 8, 16, 24), (2, 16, 8, 12), (2, 32, 4, 6)]


def test_state_carries_over_and_none_means_zero_state():
    torch.manual_seed(1)
    net = E2DepthNet(SMALL).eval()
    x = torch.randn(1, 5, 16, 24)
    with torch.no_grad():
        first, states = net(x, None)
        second, _ = net(x, states)
        zeros = [(torch.zeros_like(h), torch.zeros_like(c)) for h, c in states]
        from_zeros, _ = net(x, zeros)
    assert not torch.allclose(first, second, atol=1e-6)
    torch.testing.assert_close(first, from_zeros, rtol=0, atol=0)


def test_batch_items_are_independent():
    torch.manual_seed(2)
    net = E2DepthNet(SMALL).eval()
    x = torch.randn(3, 5, 16, 16)
    with torch.no_grad():
        batched, _ = net(x, None)
        single, _ = net(x[1:2], None)
    torch.testing.assert_close(batched[1:2], single, rtol=1e-5, atol=1e-6)


def test_unpadded_input_fails_like_the_official_network():
    net = E2DepthNet(SMALL).eval()
    with pytest.raises(RuntimeError, match="size"):
        net(torch.zeros(1, 5, 20, 20), None)


@pytest.mark.parametrize(
    ("overrides", "extra_key"),
    [
        ({"recurrent_block_type": "convgru"}, "unetrecurrent.encoders.0.recurrent_block.update_gate.weight"),
        ({"skip_type": "concat"}, "unetrecurrent.decoders.0.conv2d.weight"),
        ({"use_upsample_conv": False}, "unetrecurrent.decoders.0.transposed_conv2d.weight"),
        ({"norm": "BN"}, "unetrecurrent.resblocks.0.bn1.running_mean"),
        ({"num_encoders": 2, "num_residual_blocks": 1}, "unetrecurrent.encoders.1.conv.conv2d.weight"),
    ],
)
def test_config_variants_build_and_run(overrides, extra_key):
    cfg = ModelConfig(base_num_channels=4, **overrides)
    net = E2DepthNet(cfg).eval()
    assert extra_key in net.state_dict()
    with torch.no_grad():
        out, states = net(torch.randn(1, 5, 16, 16), None)
        out2, _ = net(torch.randn(1, 5, 16, 16), states)
    assert out.shape == out2.shape == (1, 1, 16, 16)
    if overrides.get("skip_type") == "concat":
        assert tuple(net.state_dict()[extra_key].shape) == (16, 64, 5, 5)


def test_config_round_trips_through_the_official_dict():
    cfg = ModelConfig(base_num_channels=8, recurrent_block_type="convgru")
    assert ModelConfig.from_official(cfg.to_official()) == cfg
    official = {
        "num_bins": 5,
        "skip_type": "sum",
        "recurrent_block_type": "convlstm",
        "num_encoders": 3,
        "base_num_channels": 32,
        "num_residual_blocks": 2,
        "use_upsample_conv": True,
        "norm": "none",
    }
    assert ModelConfig.from_official(official) == ModelConfig()
    assert cfg.to_official().keys() == official.keys()


def test_config_uses_official_defaults_for_missing_keys():
    assert ModelConfig.from_official({"num_bins": 5}).num_encoders == 4
    assert ModelConfig.from_official({"num_bins": 5, "norm": None}).norm == "none"


@pytest.mark.parametrize(
    ("cfg", "match"),
    [
        ({"base_num_channels": 32}, "num_bins"),
        ({"num_bins": 5, "recurrent_block_type": "lstm"}, "recurrent_block_type"),
        ({"num_bins": 5, "skip_type": "mul"}, "skip_type"),
        ({"num_bins": 5, "num_encoders": 2.5}, "num_encoders"),
        ({"num_bins": 0}, "num_bins"),
        ({"num_bins": 5, "dropout": 0.1}, "dropout"),
    ],
)
def test_bad_official_configs_are_rejected(cfg, match):
    with pytest.raises(ConfigError, match=match):
        ModelConfig.from_official(cfg)

"""The inference rewrite behind the fast paths computes the same function as the reference network."""

from __future__ import annotations

import pytest
import torch

from e2depth_ros.model import E2DepthNet, ModelConfig
from e2depth_ros.model.fast import FastE2DepthNet, PolyphaseUpsampleConv
from e2depth_ros.model.layers import UpsampleConvLayer


@pytest.mark.parametrize(("h", "w"), [(2, 2), (2, 3), (5, 7), (9, 4), (1, 6)])
def test_polyphase_decoder_equals_upsample_then_conv(h, w):
    torch.manual_seed(h * 10 + w)
    layer = UpsampleConvLayer(6, 3, kernel_size=5, padding=2).double()
    poly = PolyphaseUpsampleConv(layer).double()
    x = torch.randn(2, 6, h, w, dtype=torch.float64)
    with torch.no_grad():
        ref = layer(x)
        out = poly(x)
    assert out.shape == ref.shape == (2, 3, 2 * h, 2 * w)
    # fp32-stored folded weights: equal up to float32 rounding of the weights.
    torch.testing.assert_close(out, ref, rtol=0, atol=1e-6)


def test_polyphase_decoder_rejects_other_layers():
    with pytest.raises(ValueError, match="k5/p2"):
        PolyphaseUpsampleConv(UpsampleConvLayer(4, 2, kernel_size=3, padding=1))


def test_polyphase_keeps_channels_last():
    layer = UpsampleConvLayer(8, 4, kernel_size=5, padding=2)
    poly = PolyphaseUpsampleConv(layer).to(memory_format=torch.channels_last)
    x = torch.randn(1, 8, 6, 10).contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        assert poly(x).is_contiguous(memory_format=torch.channels_last)


@pytest.mark.parametrize(
    "config",
    [
        ModelConfig(base_num_channels=4),
        ModelConfig(base_num_channels=4, recurrent_block_type="convgru"),
        ModelConfig(base_num_channels=4, skip_type="concat", num_encoders=2),
        ModelConfig(base_num_channels=4, norm="BN", use_upsample_conv=False),
    ],
)
def test_fast_network_equals_reference_over_a_sequence(config):
    torch.manual_seed(0)
    net = E2DepthNet(config).eval()
    fast = FastE2DepthNet(net).eval()
    xs = torch.randn(3, 2, 5, 24, 40)
    ref_states = fast_states = None
    with torch.no_grad():
        for x in xs:
            ref, ref_states = net(x, ref_states)
            out, fast_states = fast(x, fast_states)
            torch.testing.assert_close(out, ref, rtol=0, atol=1e-5)

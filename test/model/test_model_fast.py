"""The inference twin behind the compiled fast path computes the same function as the reference network."""

from __future__ import annotations

import pytest
import torch

from e2depth_ros.model import E2DepthNet, ModelConfig
from e2depth_ros.model.fast import FastE2DepthNet


@pytest.mark.parametrize(
    "config",
    [
        ModelConfig(base_num_channels=4),
        ModelConfig(base_num_channels=4, recurrent_block_type="convgru"),
        ModelConfig(base_num_channels=4, skip_type="concat", num_encoders=2),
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


def test_cell_state_stays_fp32_with_bf16_weights():
    torch.manual_seed(1)
    fast = FastE2DepthNet(E2DepthNet(ModelConfig(base_num_channels=4))).eval().cast(torch.bfloat16)
    with torch.no_grad():
        out, states = fast(torch.randn(1, 5, 16, 16).bfloat16(), None)
        out, states = fast(torch.randn(1, 5, 16, 16).bfloat16(), states)
    assert out.dtype == torch.float32
    assert [(h.dtype, c.dtype) for h, c in states] == [(torch.bfloat16, torch.float32)] * 3


def test_cast_keeps_the_prediction_in_fp32():
    torch.manual_seed(2)
    net = E2DepthNet(ModelConfig(base_num_channels=4)).eval()
    fast = FastE2DepthNet(net).eval().cast(torch.bfloat16)
    assert fast.unetrecurrent.head.conv2d.weight.dtype == torch.bfloat16
    assert fast.unetrecurrent.pred.layer.conv2d.weight.dtype == torch.float32
    x = torch.randn(1, 5, 16, 24)
    with torch.no_grad():
        out, _ = fast(x.bfloat16().contiguous(memory_format=torch.channels_last), None)
        ref, _ = net(x, None)
    assert out.dtype == torch.float32
    assert (out - ref).abs().max() < 0.02

"""The inference twin behind the compiled fast path computes the same function as the reference network."""

from __future__ import annotations

import gc

import pytest
import torch

from e2depth_ros.model import E2DepthNet, ModelConfig
from e2depth_ros.model import fast as fast_module
from e2depth_ros.model.fast import FastE2DepthNet, Int8Conv2d, int8_available, quantize_gates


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


needs_int8 = pytest.mark.skipif(not int8_available(), reason="needs oneDNN int8 (x86 CPU)")


@needs_int8
def test_int8_conv_is_close_to_the_float_conv():
    torch.manual_seed(3)
    conv = torch.nn.Conv2d(16, 32, 3, padding=1)
    x = torch.randn(2, 16, 12, 20)
    with torch.no_grad():
        ref = conv(x)
        out = Int8Conv2d(conv)(x.bfloat16().contiguous(memory_format=torch.channels_last))
    assert out.shape == ref.shape
    assert (out.float() - ref).abs().max() < 0.03 * ref.abs().max()


@needs_int8
def test_quantize_gates_replaces_only_the_gate_convs_and_stays_close():
    torch.manual_seed(4)
    net = E2DepthNet(ModelConfig(base_num_channels=4)).eval()
    fast = quantize_gates(FastE2DepthNet(net).eval().cast(torch.bfloat16))
    gates = [type(e.recurrent_block.Gates) for e in fast.unetrecurrent.encoders]
    assert gates == [Int8Conv2d] * 3
    assert isinstance(fast.unetrecurrent.head.conv2d, torch.nn.Conv2d)
    xs = torch.randn(3, 1, 5, 24, 40)
    ref_states = fast_states = None
    with torch.no_grad():
        for x in xs:
            ref, ref_states = net(x, ref_states)
            out, fast_states = fast(x.bfloat16().contiguous(memory_format=torch.channels_last), fast_states)
            assert (out - ref).abs().max() < 0.02


def test_int8_conv_rejects_strided_convs():
    with pytest.raises(ValueError, match="stride 1"):
        Int8Conv2d(torch.nn.Conv2d(4, 4, 3, stride=2))


@needs_int8
def test_packed_int8_weights_are_released_with_their_module():
    conv = Int8Conv2d(torch.nn.Conv2d(4, 4, 3, padding=1))
    key = conv.key
    assert key in fast_module._PACKED
    del conv
    gc.collect()
    assert key not in fast_module._PACKED

"""int8-all-compile: every inner conv in int8 with calibrated static scales, against fp32."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

from e2depth_ros.errors import ConfigError
from e2depth_ros.model import DepthEstimator, E2DepthNet, ModelConfig, backends
from e2depth_ros.model.calibration import (
    MARGIN,
    calibrate_input_ranges,
    calibration_windows,
    quantize_convs,
    set_input_ranges,
)
from e2depth_ros.model.fast import FastE2DepthNet, Int8Conv2d, StaticInt8Conv2d, int8_available, quantize_gates

pytestmark = pytest.mark.skipif(not int8_available(), reason="needs oneDNN int8 (x86 CPU)")

SHALLOW = ModelConfig(base_num_channels=4, num_encoders=1, num_residual_blocks=0)
SMALL = ModelConfig(base_num_channels=4, num_encoders=2, num_residual_blocks=1)


def _voxels(n: int, h: int, w: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    grid = rng.standard_normal((n, 5, h, w)).astype(np.float32)
    grid[rng.random(grid.shape) < 0.7] = 0.0
    return grid


def _quantized(config: ModelConfig) -> tuple[E2DepthNet, FastE2DepthNet, dict[str, tuple[float, float]]]:
    torch.manual_seed(0)
    net = E2DepthNet(config).eval()
    fast = quantize_gates(FastE2DepthNet(net).eval().cast(torch.bfloat16))  # as the backend does
    ranges = calibrate_input_ranges(fast, calibration_windows((1, 5, 32, 48)))
    return net, quantize_convs(fast, ranges), ranges


def test_static_int8_covers_all_but_head_gates_last_decoder_and_pred():
    _, fast, ranges = _quantized(SMALL)
    unet = fast.unetrecurrent
    assert set(ranges) == {
        "encoders.0.conv.conv2d", "encoders.1.conv.conv2d", "resblocks.0.conv1", "resblocks.0.conv2",
        "decoders.0.conv2d",
    }  # fmt: skip
    assert type(unet.decoders[1].conv2d) is torch.nn.Conv2d
    assert all(type(e.recurrent_block.Gates) is Int8Conv2d for e in unet.encoders)  # dynamic scales
    assert all(lo <= 0 < hi for lo, hi in ranges.values())
    assert type(unet.head.conv2d) is torch.nn.Conv2d
    assert unet.pred.layer.conv2d.weight.dtype == torch.float32
    # the first encoder conv sees the head's ReLU output: never negative, so zero point 0 and 255 levels
    enc0 = unet.encoders[0].conv.conv2d
    assert isinstance(enc0, StaticInt8Conv2d) and ranges["encoders.0.conv.conv2d"][0] == 0.0
    assert enc0.zero_point == 0 and enc0.scale == pytest.approx(MARGIN * ranges["encoders.0.conv.conv2d"][1] / 255.0)
    enc1 = unet.encoders[1].conv.conv2d  # sees the ConvLSTM hidden state in (-1, 1): signed
    lo, hi = ranges["encoders.1.conv.conv2d"]
    assert lo < 0 and enc1.zero_point == 128 and enc1.scale == pytest.approx(MARGIN * max(-lo, hi) / 127.0)


def test_quantised_network_stays_close_to_fp32_over_a_sequence():
    net, fast, _ = _quantized(SMALL)
    voxels = torch.from_numpy(_voxels(4, 32, 48, seed=1))
    ref_states = fast_states = None
    with torch.inference_mode():
        for voxel in voxels:
            x = voxel[None]
            ref, ref_states = net(x, ref_states)
            out, fast_states = fast(x.bfloat16().contiguous(memory_format=torch.channels_last), fast_states)
            assert (out.float() - ref).abs().max() < 0.03
            assert (out.float() - ref).abs().median() < 0.005


@pytest.mark.parametrize("zero_point", [0, 128])
def test_strided_static_int8_conv_is_close_to_the_float_conv(zero_point):
    torch.manual_seed(2)
    conv = torch.nn.Conv2d(8, 16, 5, stride=2, padding=2).eval()
    x = torch.relu(torch.randn(1, 8, 20, 30))
    levels = 255.0 if zero_point == 0 else 127.0
    qconv = StaticInt8Conv2d(conv, float(x.abs().max()) / levels, zero_point)
    with torch.inference_mode():
        ref = conv(x)
        out = qconv(x.bfloat16().contiguous(memory_format=torch.channels_last))
    assert out.shape == ref.shape == (1, 16, 10, 15)
    assert (out.float() - ref).abs().max() < 0.02 * ref.abs().max()


def test_static_int8_conv_saturates_beyond_its_range():
    conv = torch.nn.Conv2d(2, 2, 1)
    qconv = StaticInt8Conv2d(conv, 1.0 / 127.0)
    x = torch.full((1, 2, 3, 3), 5.0).bfloat16().contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        np.testing.assert_allclose(qconv(x).float(), conv(torch.ones(1, 2, 3, 3)), rtol=0.02, atol=0.02)


def test_new_ranges_update_the_scales_in_place():
    _, fast, _ = _quantized(SMALL)
    conv = fast.unetrecurrent.encoders[1].conv.conv2d
    buffer = conv.scale
    set_input_ranges(fast, {"encoders.1.conv.conv2d": (-3.0, 1.5)})
    assert conv.scale is buffer and float(conv.scale) == pytest.approx(MARGIN * 3.0 / 127.0)


@pytest.mark.parametrize(
    ("conv", "scale"),
    [(torch.nn.Conv2d(2, 2, 3, stride=(1, 2), padding=1), 0.1), (torch.nn.Conv2d(2, 2, 3, padding=1), 0.0)],
)
def test_static_int8_conv_rejects_unequal_strides_and_bad_scales(conv, scale):
    with pytest.raises(ValueError):
        StaticInt8Conv2d(conv, scale)


@pytest.mark.slow
def test_int8_all_compiled_path_stays_close_to_fp32_and_recalibrates(tmp_path, monkeypatch):
    monkeypatch.setenv("E2DEPTH_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    torch.manual_seed(0)
    net = E2DepthNet(SHALLOW).eval()
    ref = DepthEstimator(net, precision="fp32")
    fast = DepthEstimator(net, precision="int8-all-compile")
    fast.warmup(30, 44)
    model = fast._backend.model
    assert isinstance(model.unetrecurrent.encoders[0].conv.conv2d, StaticInt8Conv2d)
    voxels = _voxels(4, 30, 44, seed=3)
    voxels[:, :, 3, 7] = 60.0  # a hot pixel beyond the calibrated range saturates locally
    first = []
    for voxel in voxels:
        ref_log, ref_m = ref.step(voxel)
        fast_log, fast_m = fast.step(voxel)
        first.append(fast_log)
        assert np.abs(fast_log - ref_log).max() < 0.03
        assert np.median(np.abs(fast_m - ref_m) / ref_m) < 0.01
    fast.calibrate(voxels * 4.0)  # coarser scales: the compiled graph must use them
    fast.reset()
    assert not np.array_equal(fast.step(voxels[0])[0], first[0])


def test_quantisation_failure_stays_bf16_with_a_warning(monkeypatch, caplog):
    def broken(*args, **kwargs):
        raise RuntimeError("no int8 kernels")

    monkeypatch.setattr(backends, "quantize_convs", broken)
    monkeypatch.setattr(backends.torch, "compile", lambda model, **kwargs: model)
    torch.manual_seed(1)
    net = E2DepthNet(SHALLOW).eval()
    voxel = _voxels(1, 16, 24, seed=2)[0]
    with caplog.at_level(logging.WARNING, logger="e2depth_ros.model.backends"):
        fast = DepthEstimator(net, precision="int8-all-compile")
        log_depth, _ = fast.step(voxel)
    assert "static int8 quantisation failed (RuntimeError: no int8 kernels); those convs stay bf16" in caplog.text
    assert not any(isinstance(m, StaticInt8Conv2d) for m in fast._backend.model.modules())
    ref, _ = DepthEstimator(net, precision="fp32").step(voxel)
    assert np.abs(log_depth - ref).max() < 0.02


def test_calibrate_checks_its_input_and_is_ignored_by_float_paths():
    est = DepthEstimator(E2DepthNet(SHALLOW).eval(), precision="fp32")
    est.calibrate(_voxels(2, 16, 24, seed=4))
    assert not est.has_state
    with pytest.raises(ConfigError, match="calibration voxels"):
        est.calibrate(np.zeros((5, 16, 24), np.float32))
    with pytest.raises(ConfigError, match="NaN"):
        est.calibrate(np.full((1, 5, 16, 24), np.nan, np.float32))

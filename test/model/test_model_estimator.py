"""DepthEstimator: official equality on the fixture, padding, state handling, precision paths."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import torch

from e2depth_ros.depth_encoding import DepthEncoding
from e2depth_ros.errors import ConfigError
from e2depth_ros.model import CropParameters, DepthEstimator, E2DepthNet, ModelConfig, pad_to_multiple
from e2depth_ros.model.backends import BACKENDS

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "official_fixture"
SMALL = ModelConfig(base_num_channels=4)
FAST_EAGER_CPU = [p for p in BACKENDS if p not in ("fp32", "fp16") and "compile" not in p]


def _net(seed: int = 0, config: ModelConfig = SMALL) -> E2DepthNet:
    torch.manual_seed(seed)
    return E2DepthNet(config)


def _voxels(n: int, h: int, w: int, seed: int = 0, batch: int | None = None) -> np.ndarray:
    rng = np.random.default_rng(seed)
    shape = (n, 5, h, w) if batch is None else (n, batch, 5, h, w)
    grid = rng.standard_normal(shape).astype(np.float32)
    grid[rng.random(shape) < 0.7] = 0.0  # sparse like real event grids
    return grid


@pytest.mark.parametrize("name", ["official_full", "official_compressed"])
def test_fp32_equals_the_official_implementation(name):
    voxels = np.load(FIXTURE / "voxels.npy")
    estimator = DepthEstimator.from_checkpoint(FIXTURE / f"{name}.pth.tar", precision="fp32")
    outputs = [estimator.step(v) for v in voxels]
    log_depth = np.stack([o[0] for o in outputs])
    depth_m = np.stack([o[1] for o in outputs])
    ref_log = np.load(FIXTURE / "pred_log_depth.npy")
    ref_m = np.load(FIXTURE / "pred_depth_m.npy")
    assert log_depth.dtype == depth_m.dtype == np.float32
    assert log_depth.shape == ref_log.shape == (4, 100, 140)
    np.testing.assert_allclose(log_depth, ref_log, rtol=0, atol=1e-5)
    np.testing.assert_allclose(depth_m, ref_m, rtol=5e-5, atol=1e-4)


@pytest.mark.parametrize(
    ("height", "width", "pads", "rows", "cols"),
    [
        (260, 346, (3, 3, 2, 2), (2, 262), (3, 349)),  # DENSE/MVSEC, spec section 1
        (100, 140, (2, 2, 2, 2), (2, 102), (2, 142)),  # fixture manifest
        (259, 345, (4, 3, 3, 2), (3, 262), (4, 349)),  # odd: ceil on the left/top
        (480, 640, (0, 0, 0, 0), (0, 480), (0, 640)),
    ],
)
def test_padding_geometry_matches_official_crop_parameters(height, width, pads, rows, cols):
    crop = CropParameters(height, width, 3)
    assert crop.pads == pads
    assert crop.crop == (slice(*rows), slice(*cols))
    x = torch.randn(1, 5, height, width)
    padded, params = pad_to_multiple(x, 3)
    assert params == crop
    assert padded.shape[-2] % 8 == 0 and padded.shape[-1] % 8 == 0
    torch.testing.assert_close(padded, torch.nn.ReflectionPad2d(pads)(x), rtol=0, atol=0)
    torch.testing.assert_close(crop.crop_back(padded), x, rtol=0, atol=0)


def test_too_small_sensor_is_a_config_error():
    with pytest.raises(ConfigError, match="height 3 px is too small"):
        CropParameters(3, 40, 3)


def test_two_steps_differ_and_reset_restores_the_first_output():
    estimator = DepthEstimator(_net(1))
    voxel = _voxels(1, 20, 30)[0]
    first, first_m = estimator.step(voxel)
    second, _ = estimator.step(voxel)
    assert first.shape == first_m.shape == (20, 30)
    assert np.abs(first - second).max() > 1e-4
    estimator.reset()
    again, again_m = estimator.step(voxel)
    np.testing.assert_array_equal(again, first)
    np.testing.assert_array_equal(again_m, first_m)


def test_depth_is_the_metric_encoding_of_log_depth():
    encoding = DepthEncoding(max_depth=50.0, alpha=3.0)
    estimator = DepthEstimator(_net(2), encoding=encoding)
    log_depth, depth_m = estimator.step(_voxels(1, 16, 16)[0])
    np.testing.assert_allclose(depth_m, 50.0 * np.exp(3.0 * (log_depth.astype(np.float64) - 1.0)), rtol=1e-6)
    assert bool(((log_depth > 0) & (log_depth < 1)).all())


def test_size_change_resets_the_state_with_a_log_line(caplog):
    net = _net(3)
    estimator = DepthEstimator(net)
    small, large = _voxels(2, 16, 24), _voxels(1, 24, 32, seed=1)[0]
    estimator.step(small[0])
    estimator.step(small[1])
    with caplog.at_level(logging.INFO, logger="e2depth_ros.model.estimator"):
        after_change, _ = estimator.step(large)
    assert "resetting the recurrent state" in caplog.text
    fresh, _ = DepthEstimator(net).step(large)
    np.testing.assert_array_equal(after_change, fresh)


def test_batched_steps_equal_independent_streams():
    net = _net(4)
    seq = _voxels(3, 16, 20, batch=2)  # (T, N, B, H, W)
    batched = DepthEstimator(net)
    outs = [batched.step(seq[t]) for t in range(3)]
    assert outs[0][0].shape == outs[0][1].shape == (2, 16, 20)
    for item in range(2):
        single = DepthEstimator(net)
        for t in range(3):
            log_depth, _ = single.step(seq[t, item])
            np.testing.assert_allclose(outs[t][0][item], log_depth, rtol=0, atol=1e-6)


def test_batch_size_change_resets_the_state():
    net = _net(5)
    estimator = DepthEstimator(net)
    estimator.step(_voxels(1, 16, 16, batch=2)[0])
    out, _ = estimator.step(_voxels(1, 16, 16, seed=3, batch=1)[0])
    fresh, _ = DepthEstimator(net).step(_voxels(1, 16, 16, seed=3, batch=1)[0])
    np.testing.assert_array_equal(out, fresh)


def test_tensor_input_and_warmup_leave_a_fresh_state():
    net = _net(6)
    voxel = _voxels(1, 16, 24)[0]
    estimator = DepthEstimator(net)
    estimator.warmup(16, 24)
    assert not estimator.has_state
    out, _ = estimator.step(torch.from_numpy(voxel))
    fresh, _ = DepthEstimator(net).step(voxel)
    np.testing.assert_array_equal(out, fresh)


@pytest.mark.parametrize(("height", "width"), [(260, 346), (480, 640), (720, 1280)])
def test_common_sensor_sizes(height, width):
    estimator = DepthEstimator(_net(7, ModelConfig(base_num_channels=2)))
    voxel = np.zeros((5, height, width), np.float32)
    voxel[:, height // 3, width // 4] = 1.0
    log_depth, depth_m = estimator.step(voxel)
    assert log_depth.shape == depth_m.shape == (height, width)
    assert np.isfinite(depth_m).all()


@pytest.mark.parametrize(
    ("voxel", "match"),
    [
        (np.zeros((4, 16, 16), np.float32), r"B = 5 bins, got \(4, 16, 16\)"),
        (np.zeros((16, 16), np.float32), r"got \(16, 16\)"),
        (np.full((5, 16, 16), np.nan, np.float32), "NaN or infinite"),
    ],
)
def test_bad_voxels_are_config_errors(voxel, match):
    with pytest.raises(ConfigError, match=match):
        DepthEstimator(_net()).step(voxel)


def test_finite_check_sees_a_single_inf_and_accepts_an_overflowing_sum():
    voxel = np.zeros((5, 16, 16), np.float32)
    voxel[2, 3, 4] = -np.inf
    with pytest.raises(ConfigError, match="NaN or infinite"):
        DepthEstimator(_net()).step(voxel)
    huge = np.full((5, 16, 16), np.finfo(np.float32).max, np.float32)  # finite, but its sum is inf
    _, depth_m = DepthEstimator(_net()).step(huge)
    assert np.isfinite(depth_m).all()


def test_bad_precision_and_device():
    with pytest.raises(ConfigError, match="unknown precision 'int4'"):
        DepthEstimator(_net(), precision="int4")
    with pytest.raises(ConfigError, match="unknown device 'gpu9'"):
        DepthEstimator(_net(), device="gpu9")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="CUDA is not available"):
            DepthEstimator(_net(), device="cuda")
        with pytest.raises(ConfigError, match="'fp16' needs a CUDA device"):
            DepthEstimator(_net(), precision="fp16")


@pytest.mark.parametrize("precision", FAST_EAGER_CPU)
def test_fast_cpu_paths_stay_close_to_fp32(precision):
    net = _net(8, ModelConfig(base_num_channels=8))
    voxels = _voxels(4, 40, 56, seed=8)
    ref = DepthEstimator(net, precision="fp32")
    fast = DepthEstimator(net, precision=precision)
    fast.warmup(40, 56)
    for voxel in voxels:
        ref_log, ref_m = ref.step(voxel)
        fast_log, fast_m = fast.step(voxel)
        assert np.abs(fast_log - ref_log).max() < 0.02
        assert np.median(np.abs(fast_m - ref_m) / ref_m) < 0.01


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("precision", ["fp32", "fp16", "bf16"])
def test_cuda_paths_match_cpu_fp32(precision):
    net = _net(9, ModelConfig(base_num_channels=8))
    voxels = _voxels(3, 40, 56, seed=9)
    ref = DepthEstimator(net)
    gpu = DepthEstimator(net, device="cuda", precision=precision)
    atol = 1e-5 if precision == "fp32" else 0.02
    for voxel in voxels:
        np.testing.assert_allclose(gpu.step(voxel)[0], ref.step(voxel)[0], rtol=0, atol=atol)

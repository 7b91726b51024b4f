"""The torch.compile fast path (slow: one inductor compilation of a small network)."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

from e2depth_ros.model import DepthEstimator, E2DepthNet, ModelConfig, backends

# A shallow network keeps the (cold) compilation short; the code path is the full one.
SHALLOW = ModelConfig(base_num_channels=4, num_encoders=1, num_residual_blocks=0)


def _voxels(n: int, h: int, w: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    grid = rng.standard_normal((n, 5, h, w)).astype(np.float32)
    grid[rng.random(grid.shape) < 0.7] = 0.0
    return grid


#: compiled path -> largest |log depth - fp32| allowed: bf16 rounding, or fp32 reassociation only
COMPILED_TOLERANCE = {"bf16-compile": 0.02, "fp32-compile": 1e-5}


@pytest.mark.slow
@pytest.mark.parametrize("precision", sorted(COMPILED_TOLERANCE))
def test_compiled_path_stays_close_to_fp32_and_resets(tmp_path, monkeypatch, precision):
    """int8-compile differs from bf16-compile only in the gate convs, checked in test_model_int8.py."""
    monkeypatch.setenv("E2DEPTH_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    torch.manual_seed(0)
    net = E2DepthNet(SHALLOW).eval()
    ref = DepthEstimator(net, precision="fp32")
    fast = DepthEstimator(net, precision=precision)
    fast.warmup(30, 44)
    assert any((tmp_path / "inductor").iterdir()), "compiled code is cached under $E2DEPTH_CACHE_DIR"
    voxels = _voxels(4, 30, 44, seed=1)
    outputs = []
    for voxel in voxels:
        ref_log, ref_m = ref.step(voxel)
        fast_log, fast_m = fast.step(voxel)
        outputs.append(fast_log)
        assert np.abs(fast_log - ref_log).max() < COMPILED_TOLERANCE[precision]
        assert np.median(np.abs(fast_m - ref_m) / ref_m) < 10 * COMPILED_TOLERANCE[precision]
    fast.reset()
    np.testing.assert_array_equal(fast.step(voxels[0])[0], outputs[0])


@pytest.mark.parametrize(("precision", "eager"), [("bf16-compile", "bf16"), ("fp32-compile", "fp32")])
def test_compile_failure_falls_back_to_eager_with_a_warning(monkeypatch, caplog, precision, eager):
    def broken_compile(model, **kwargs):
        def run(*args):
            raise RuntimeError("no C++ compiler")

        return run

    monkeypatch.setattr(backends.torch, "compile", broken_compile)
    torch.manual_seed(1)
    net = E2DepthNet(SHALLOW).eval()
    voxel = _voxels(1, 16, 24, seed=2)[0]
    with caplog.at_level(logging.WARNING, logger="e2depth_ros.model.backends"):
        fast = DepthEstimator(net, precision=precision)
        log_depth, _ = fast.step(voxel)
    assert "torch.compile failed (RuntimeError: no C++ compiler)" in caplog.text
    reference, _ = DepthEstimator(net, precision=eager).step(voxel)
    np.testing.assert_array_equal(log_depth, reference)

"""The int8-compile fast path against fp32 (slow: one inductor compilation of a small network)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from e2depth_ros.errors import ConfigError
from e2depth_ros.model import DepthEstimator, E2DepthNet, ModelConfig
from e2depth_ros.model.fast import int8_available

SHALLOW = ModelConfig(base_num_channels=4, num_encoders=1, num_residual_blocks=0)


@pytest.mark.slow
@pytest.mark.skipif(not int8_available(), reason="needs oneDNN int8 (x86 CPU)")
def test_int8_compiled_path_stays_close_to_fp32(tmp_path, monkeypatch):
    monkeypatch.setenv("E2DEPTH_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    torch.manual_seed(0)
    net = E2DepthNet(SHALLOW).eval()
    ref = DepthEstimator(net, precision="fp32")
    fast = DepthEstimator(net, precision="int8-compile")
    fast.warmup(30, 44)
    rng = np.random.default_rng(3)
    voxels = rng.standard_normal((4, 5, 30, 44)).astype(np.float32)
    voxels[rng.random(voxels.shape) < 0.7] = 0.0
    voxels[:, :, 3, 7] = 60.0  # a hot pixel stretches the dynamic quantisation range
    for voxel in voxels:
        ref_log, ref_m = ref.step(voxel)
        fast_log, fast_m = fast.step(voxel)
        assert np.abs(fast_log - ref_log).max() < 0.03
        assert np.median(np.abs(fast_m - ref_m) / ref_m) < 0.01


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_int8_is_cpu_only():
    with pytest.raises(ConfigError, match="int8-compile"):
        DepthEstimator(E2DepthNet(SHALLOW), device="cuda", precision="int8-compile")

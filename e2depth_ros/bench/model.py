"""``e2depth bench`` section ``model``: one network step, fast paths against the fp32 reference.

The reference is the plain fp32 eager path (the same arithmetic as the official
``E2VIDRecurrent``) on the same random weights and inputs, measured in the same
run, interleaved round by round so that load from other processes hits every
candidate alike.  Accuracy is the metric-depth difference to fp32 over a short
stateful sequence, so drift of the recurrent state is included.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import torch

from e2depth_ros.bench.result import Result, best_of
from e2depth_ros.errors import ConfigError
from e2depth_ros.model import DepthEstimator, E2DepthNet, ModelConfig
from e2depth_ros.model.backends import BACKENDS

__all__ = ["run"]

log = logging.getLogger(__name__)

SECTION = "model"


def _voxels(steps: int, height: int, width: int, seed: int = 0) -> np.ndarray:
    """Sparse, normalised-looking grids (about 15% non-zero cells), (T, 5, H, W) float32."""
    rng = np.random.default_rng(seed)
    grid = rng.standard_normal((steps, 5, height, width)).astype(np.float32)
    grid[rng.random(grid.shape) > 0.15] = 0.0
    return grid


def _fast_paths(device: torch.device) -> list[str]:
    skip = {"fp32"} | ({"fp16"} if device.type != "cuda" else set())
    return [p for p in BACKENDS if p not in skip]


def run(quick: bool = False) -> list[Result]:
    """Step time at 346x260 (padded 352x264), batch 1, base 32 (quick: base 8, fewer rounds)."""
    height, width = 260, 346
    config = ModelConfig(base_num_channels=8 if quick else 32)
    rounds, steps = (3, 3) if quick else (12, 8)
    device = torch.device("cpu")
    torch.manual_seed(0)
    net = E2DepthNet(config).eval()
    voxels = _voxels(steps, height, width)
    label = f"{width}x{height} b1 base{config.base_num_channels}"

    estimators: dict[str, DepthEstimator] = {"fp32": DepthEstimator(net, device=device, precision="fp32")}
    warmup_s: dict[str, float] = {}
    for precision in _fast_paths(device):
        start = time.perf_counter()
        try:
            est = DepthEstimator(net, device=device, precision=precision)
            est.warmup(height, width)
        except ConfigError as err:
            log.warning("bench model: skipping %s: %s", precision, err)
            continue
        warmup_s[precision] = time.perf_counter() - start
        estimators[precision] = est

    outputs = {name: [est.step(v)[1] for v in voxels] for name, est in estimators.items()}
    best = dict.fromkeys(estimators, float("inf"))
    for _ in range(rounds):
        for name, est in estimators.items():
            best[name] = min(best[name], best_of(lambda est=est: est.step(voxels[-1]), repeat=1, min_time_s=0.0))

    ref_ms = best["fp32"] * 1e3
    results = [Result(SECTION, f"step fp32 eager {label}", ref_ms, "ms", extra={"threads": torch.get_num_threads()})]
    ref = np.stack(outputs["fp32"])
    for name in estimators:
        if name == "fp32":
            continue
        diff = np.abs(np.stack(outputs[name]) - ref)
        ms = best[name] * 1e3
        results.append(
            Result(
                SECTION,
                f"step {name} {label}",
                ms,
                "ms",
                baseline=ref_ms,
                baseline_name="fp32 eager",
                ratio=ref_ms / ms,
                extra={
                    "max_abs_depth_diff_m": float(diff.max()),
                    "median_abs_depth_diff_m": float(np.median(diff)),
                    "median_rel_depth_diff": float(np.median(diff / ref)),
                    "warmup_s": warmup_s[name],
                    "steps_compared": steps,
                },
            )
        )
    return results

"""``e2depth bench`` section ``model``: one network step, fast paths against the fp32 reference.

The reference is the plain fp32 eager path (the same arithmetic as the official
``E2VIDRecurrent``) on the same random weights and inputs, measured in the same
run, interleaved round by round so that load from other processes hits every
candidate alike.  Accuracy is the metric-depth difference to fp32 over a short
stateful sequence, so drift of the recurrent state is included.

Paths the CPU cannot run natively are skipped with a log line, not timed: bf16 and
the compiled bf16/int8 paths are emulated without AVX512-BF16/AMX (8-9x slower than
fp32 on an AVX2-only EPYC, which is no news and took the section past 25 minutes).

The second part times the shipped model through the whole pipeline (voxelisation,
network, resize back) at the DAVIS346 geometry (346x260, f = 223 px) with the
canonical-camera transform off and on.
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


#: paths that only run natively with bf16 hardware on a CPU (AVX512-BF16 / AMX)
_NEEDS_NATIVE_BF16 = ("bf16", "bf16-compile", "int8-compile", "int8-all-compile")
DAVIS346_FOCAL_PX = 223.0


def _fast_paths(device: torch.device) -> list[str]:
    from e2depth_ros.model.precision import cpu_has_native_bf16

    skip = {"fp32"} | ({"fp16"} if device.type != "cuda" else set())
    if device.type == "cpu" and not cpu_has_native_bf16():
        log.warning("bench model: no native bf16 on this CPU: skipping the emulated %s", ", ".join(_NEEDS_NATIVE_BF16))
        skip |= set(_NEEDS_NATIVE_BF16)
    return [p for p in BACKENDS if p not in skip]


def _windows(n: int, width: int, height: int, per_window: int = 60_000):
    """``n`` 50 ms windows of random events (about 1.2 M ev/s) at ``width`` x ``height``."""
    from e2depth_ros.types import EventBatch, Window

    rng = np.random.default_rng(1)
    out = []
    for k in range(n):
        t = np.sort(rng.integers(k * 50_000_000, (k + 1) * 50_000_000, per_window)).astype(np.int64)
        x = rng.integers(0, width, per_window).astype(np.uint16)
        y = rng.integers(0, height, per_window).astype(np.uint16)
        p = np.where(rng.random(per_window) < 0.5, -1, 1).astype(np.int8)
        batch = EventBatch(x, y, t, p, width, height)
        out.append(Window(events=batch, t_start_ns=k * 50_000_000, t_end_ns=(k + 1) * 50_000_000, index=k))
    return out


def _camera_results(quick: bool) -> list[Result]:
    """The shipped model through ``DepthPipeline.infer`` at 346x260, transform off vs on."""
    from e2depth_ros.camera import CameraSetup
    from e2depth_ros.model.shipped import shipped_checkpoint
    from e2depth_ros.pipeline import DepthPipeline

    path = shipped_checkpoint()
    if path is None:
        log.warning("bench model: no shipped model, skipping the canonical-camera comparison")
        return []
    est = DepthEstimator.from_checkpoint(path)
    if est.camera is None:
        log.warning("bench model: %s records no training camera, skipping the canonical-camera comparison", path.name)
        return []
    windows = _windows(3 if quick else 6, 346, 260)
    best = {}
    network = {}
    for mode in ("off", "auto"):
        setup = CameraSetup(mode, est.camera, DAVIS346_FOCAL_PX, "bench")
        pipe = DepthPipeline(est, camera=setup)
        est.reset()
        pipe.infer(windows[0])
        t = []
        for w in windows[1:]:
            start = time.perf_counter()
            pipe.infer(w)
            t.append(time.perf_counter() - start)
        best[mode] = min(t) * 1e3
        network[mode] = setup.describe(346, 260)["network_resolution"]
    label = f"{path.stem} 346x260 f={DAVIS346_FOCAL_PX:g} px"
    common = {"threads": torch.get_num_threads(), "canonical_focal_px": est.camera.canonical_focal_px}
    return [
        Result(SECTION, f"pipeline step, transform off {label}", best["off"], "ms",
               extra={**common, "network_resolution": network["off"]}),
        Result(SECTION, f"pipeline step, canonical camera {label}", best["auto"], "ms", baseline=best["off"],
               baseline_name="transform off", ratio=best["off"] / best["auto"],
               extra={**common, "network_resolution": network["auto"]}),
    ]  # fmt: skip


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
    return results + _camera_results(quick)

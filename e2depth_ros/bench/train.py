"""``e2depth bench`` section ``train``: training throughput, precision, ranks, and the data loader.

Four measurements, each against a baseline taken in the same run:

- **network step** (samples/s = clips/s) at the official clip geometry, 112 px crops of
  a 346x260 sensor scaled to 56 px, 8 frames per clip (quick: 4), batch 2, fp32 against
  bf16 autocast (and fp16 on CUDA).  Without native bf16 (no AMX/AVX512-BF16) bf16 is
  emulated and many times slower: it is time-boxed to two steps and flagged, not skipped,
  so the number is on record.  The loss of every timed step is compared to fp32 on the
  same weights and batches (``max_rel_loss_diff``).
  fp32 with ``channels_last`` and with ``torch.compile`` (full run only: the first
  step compiles for about 2 minutes on 2 cores; ``total_s`` has it) against plain fp32.
- **ranks**: one process against ``torchrun``-style 2 ranks (gloo) at the same global
  batch, both through ``Trainer.fit``.

Every process runs one intra-op thread: on a shared 2-core machine two threads per
process were several times slower than one under load (spin-waiting oversubscription),
which would measure the scheduler, not the training.
- **loader**: clips/s that a ``DataLoader`` (0 and 2 workers) delivers from the
  memory-mapped voxel cache at full sensor size, against the network's samples/s: a
  ratio above 1 means the loader is not the bottleneck.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from e2depth_ros.bench.result import Result
from e2depth_ros.model import E2DepthNet, ModelConfig
from e2depth_ros.train.data import ClipDataset, FrameSequence
from e2depth_ros.train.trainer import TrainConfig, Trainer

__all__ = ["run"]

log = logging.getLogger(__name__)

SECTION = "train"
WIDTH, HEIGHT = 346, 260
CROP, SCALE = 112, 0.5


def _sequence(frames: int, seed: int = 0, name: str = "bench") -> FrameSequence:
    """Sparse normalised-looking grids (about 15% non-zero) and a smooth depth ramp with an invalid band."""
    rng = np.random.default_rng(seed)
    voxels = rng.standard_normal((frames, 5, HEIGHT, WIDTH)).astype(np.float32)
    voxels[rng.random(voxels.shape) > 0.15] = 0.0
    depth = np.broadcast_to(np.linspace(3.0, 40.0, HEIGHT, dtype=np.float32)[:, None], (frames, HEIGHT, WIDTH)).copy()
    depth[:, :10] = np.nan
    return FrameSequence(name, voxels, depth, np.arange(frames, dtype=np.int64) * 50_000_000)


def _dataset(seq: FrameSequence, seq_len: int) -> ClipDataset:
    return ClipDataset([seq], seq_len=seq_len, crop=CROP, scale=SCALE, seed=0)


def _batches(ds: ClipDataset, batch: int, n: int) -> list[dict[str, torch.Tensor]]:
    out = []
    for k in range(n):
        items = [ds[(k * batch + j) % len(ds)] for j in range(batch)]
        out.append({key: torch.stack([it[key] for it in items]) for key in items[0]})
    return out


def _network(amp: str, base: int, batches: list, device: str, steps: int, **options: bool) -> tuple[float, list[float]]:
    """Median samples/s of ``steps`` timed optimiser steps (after one warm-up) and their losses.

    ``options`` are :class:`TrainConfig` layout switches (``channels_last``, ``compile``);
    the warm-up step, which compiles, is not timed.
    """
    torch.manual_seed(0)
    config = TrainConfig(device=device, amp=amp, **options)
    trainer = Trainer(E2DepthNet(ModelConfig(base_num_channels=base)), config)
    trainer.train_step(batches[0])
    times, losses = [], []
    for b in batches[1 : steps + 1]:
        start = time.perf_counter()
        losses.append(trainer.train_step(b)["loss"])
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        times.append(time.perf_counter() - start)
    return batches[0]["voxels"].shape[0] / float(np.median(times)), losses


def _max_rel_diff(losses: list[float], ref_losses: list[float]) -> float:
    """Largest relative difference of the timed steps' losses to fp32's (a time-boxed run has fewer)."""
    return max(abs(a - b) / abs(b) for a, b in zip(losses, ref_losses, strict=False))


def _precision_results(quick: bool, base: int, seq_len: int, batch: int) -> tuple[list[Result], float]:
    from e2depth_ros.model.precision import cpu_has_native_bf16

    steps = 3 if quick else 6
    label = f"crop {CROP}->{round(CROP * SCALE)} px, L={seq_len}, batch {batch}, base {base}"
    batches = _batches(_dataset(_sequence(seq_len + 8), seq_len), batch, steps + 1)
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    results, cpu_fp32 = [], 0.0
    for device in devices:
        moved = [{k: v.to(device) for k, v in b.items()} for b in batches]
        ref, ref_losses = _network("off", base, moved, device, steps)
        if device == "cpu":
            cpu_fp32 = ref
        common = {"threads": torch.get_num_threads(), "device": device}
        results.append(Result(SECTION, f"train step fp32 {device} {label}", ref, "samples/s", extra=common))
        for amp in ("bf16", "fp16") if device == "cuda" else ("bf16",):
            emulated = device == "cpu" and not cpu_has_native_bf16()
            n = 2 if emulated else steps  # emulated bf16 is slow: time-boxed, flagged
            if emulated:
                log.warning("bench train: no native bf16 on this CPU: timing emulated bf16 on %d steps only", n)
            rate, losses = _network(amp, base, moved[: n + 1], device, n)
            diff = _max_rel_diff(losses, ref_losses)
            results.append(Result(
                SECTION, f"train step {amp} autocast {device} {label}", rate, "samples/s", baseline=ref,
                baseline_name="fp32", ratio=rate / ref,
                extra={**common, "emulated_bf16": emulated, "max_rel_loss_diff": diff, "steps_timed": n},
            ))  # fmt: skip
        for name, options in _layouts(quick):
            start = time.perf_counter()
            rate, losses = _network("off", base, moved, device, steps, **options)
            diff = _max_rel_diff(losses, ref_losses)
            results.append(Result(
                SECTION, f"train step fp32 {name} {device} {label}", rate, "samples/s", baseline=ref,
                baseline_name="fp32", ratio=rate / ref,
                extra={**common, "max_rel_loss_diff": diff, "total_s": round(time.perf_counter() - start, 1)},
            ))  # fmt: skip
    return results, cpu_fp32


def _layouts(quick: bool) -> list[tuple[str, dict[str, bool]]]:
    """fp32 variants against plain fp32: channels_last, and torch.compile (minutes of compiling: full run only)."""
    layouts = [("channels_last", {"channels_last": True})]
    if not quick:
        layouts.append(("torch.compile", {"compile": True}))
    return layouts


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ranks_results(quick: bool, base: int, seq_len: int, batch: int) -> list[Result]:
    """Global samples/s of 1 process and of 2 gloo ranks (1 thread each), same global batch."""
    steps = 4 if quick else 10
    rates = {}
    with tempfile.TemporaryDirectory() as tmp:
        for ranks in (1, 2):
            out = Path(tmp) / f"ranks{ranks}.json"
            worker = ["-m", "e2depth_ros.bench.train", "--worker", str(out), "--steps", str(steps),
                      "--batch", str(2 * batch // ranks), "--base", str(base), "--seq-len", str(seq_len),
                      "--threads", "1"]  # fmt: skip
            cmd = [sys.executable, *worker]
            if ranks > 1:
                cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", str(ranks),
                       "--master_addr", "127.0.0.1", "--master_port", str(_free_port()), *worker]  # fmt: skip
            proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
            if proc.returncode != 0:
                log.warning("bench train: the %d-rank run failed: %s", ranks, proc.stderr[-2000:])
                return []
            rates[ranks] = json.loads(out.read_text())["samples_per_s"]
    label = f"global batch {2 * batch}, L={seq_len}, base {base}, 1 thread per rank"
    return [
        Result(SECTION, f"fit 1 rank {label}", rates[1], "samples/s"),
        Result(SECTION, f"fit 2 gloo ranks {label}", rates[2], "samples/s", baseline=rates[1],
               baseline_name="1 rank", ratio=rates[2] / rates[1]),
    ]  # fmt: skip


def _loader_results(quick: bool, seq_len: int, batch: int, network_rate: float) -> list[Result]:
    """Clips/s from the memory-mapped cache through a DataLoader, against the network's samples/s."""
    from e2depth_ros.train.cache import VoxelCache

    frames = 24 if quick else 96
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        source = Path(tmp) / "source.bin"
        source.write_bytes(b"bench")
        seq = VoxelCache(Path(tmp) / "cache").get("bench", [source], {"bench": 1}, lambda _a: _sequence(frames))
        ds = _dataset(seq, seq_len)
        for workers in (0, 2):
            sampler = torch.utils.data.RandomSampler(ds, replacement=True, num_samples=len(ds) * (2 if quick else 4))
            loader = torch.utils.data.DataLoader(ds, batch_size=batch, sampler=sampler, num_workers=workers)
            it = iter(loader)
            next(it)  # worker start-up is not throughput
            start, clips = time.perf_counter(), 0
            for b in it:
                clips += b["voxels"].shape[0]
            rate = clips / (time.perf_counter() - start)
            results.append(Result(
                SECTION, f"loader from cache, {workers} workers, 346x260 -> crop {CROP}->{round(CROP * SCALE)}, "
                f"L={seq_len}", rate, "clips/s", baseline=network_rate, baseline_name="network fp32 step",
                ratio=rate / network_rate if network_rate else None,
                extra={"cache_mb": round(seq.voxels.nbytes / 2**20, 1), "loader_is_bottleneck": rate < network_rate},
            ))  # fmt: skip
        del seq, ds
    return results


def run(quick: bool = False) -> list[Result]:
    """Quick: base 8, 4-frame clips, few steps; full: base 32 (official), 8-frame clips."""
    from e2depth_ros.evaluation.runtime import torch_threads

    base, seq_len, batch = (8, 4, 2) if quick else (32, 8, 2)
    with torch_threads(1):
        precision, network_rate = _precision_results(quick, base, seq_len, batch)
        loader = _loader_results(quick, seq_len, batch, network_rate)
    return precision + _ranks_results(quick, base, seq_len, batch) + loader


def _worker(argv: list[str]) -> None:
    """One rank of the ranks comparison (``python -m e2depth_ros.bench.train --worker OUT ...``)."""
    from e2depth_ros.train.distributed import init_distributed

    ap = argparse.ArgumentParser()
    ap.add_argument("--worker", type=Path, required=True)
    for name in ("--steps", "--batch", "--base", "--seq-len", "--threads"):
        ap.add_argument(name, type=int, required=True)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    ctx = init_distributed("cpu", timeout_s=600)
    torch.manual_seed(0)
    warm = 2
    config = TrainConfig(steps=args.steps + warm, batch=args.batch, log_every=0)
    trainer = Trainer(E2DepthNet(ModelConfig(base_num_channels=args.base)), config, dist=ctx)
    stamps: list[float] = []
    trainer.fit(
        _dataset(_sequence(args.seq_len + 16), args.seq_len), on_step=lambda *_: stamps.append(time.perf_counter())
    )
    if ctx.is_main:
        seconds = stamps[-1] - stamps[warm - 1]
        rate = args.steps * args.batch * ctx.world_size / seconds
        args.worker.write_text(json.dumps({"samples_per_s": rate, "world_size": ctx.world_size}))
    ctx.shutdown()


if __name__ == "__main__":
    _worker(sys.argv[1:])

"""One rank of a tiny training run, for the distributed tests (run by torchrun, or alone for one rank).

``python ddp_worker.py RESULT.pt --batch B --steps N [--resume CKPT] [--out-base DIR] [--save-every K]``

Trains a base-4 network on two synthetic moving-edge sequences through ``Trainer.fit``
(per-sample SI and mean gradient reduction, so that a W-rank run is the same
arithmetic as one process with the W-times batch) and records, on every step, the loss
and the largest weight difference between ranks.  Rank ``r`` gets ``--out-base/rank{r}``
as its output directory, so a file written by any rank but 0 would show up there.
Rank 0 saves the record, with the final weights, to ``RESULT.pt``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from torch import distributed as dist

from e2depth_ros.model import E2DepthNet, ModelConfig, load_checkpoint
from e2depth_ros.train.data import ClipDataset, FrameSequence, sequence_from_events
from e2depth_ros.train.distributed import init_distributed
from e2depth_ros.train.trainer import TrainConfig, Trainer
from e2depth_ros.types import EventBatch

W, H, FRAMES, PERIOD = 40, 32, 12, 50_000_000
T0 = 1_500_000_000 * 10**9


def sequences() -> list[FrameSequence]:
    """Two recordings of an edge sweeping across a wall (different speeds and depths)."""
    out = []
    for k, depth_m in enumerate((12.0, 25.0)):
        rng = np.random.default_rng(k)
        stamps = T0 + PERIOD * np.arange(1, FRAMES + 1, dtype=np.int64)
        t = np.sort(rng.integers(T0, stamps[-1] + 1, 5000)).astype(np.int64)
        x = ((t - T0) / (stamps[-1] - T0) * (W - 1) * (k + 1) % W).astype(np.uint16)
        y = rng.integers(0, H, t.size).astype(np.uint16)
        p = np.where(rng.random(t.size) < 0.7, 1, -1).astype(np.int8)
        depth = np.full((FRAMES, H, W), depth_m, np.float32)
        depth[:, :, : W // 2] *= 0.5
        depth[:, :2] = np.nan
        out.append(sequence_from_events(f"edge{k}", EventBatch(x, y, t, p, W, H, "cam"), depth, stamps))
    return out


def dataset() -> ClipDataset:
    return ClipDataset(sequences(), seq_len=3, crop=16, scale=1.0, seed=5)


def config(batch: int, steps: int, save_every: int = 0) -> TrainConfig:
    return TrainConfig(
        steps=steps, batch=batch, lr=2e-3, si_lambda=0.5, si_reduction="per_sample", grad_reduction="mean",
        log_every=1, save_every=save_every, seed=3,
    )  # fmt: skip


def flat_weights(model: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in model.parameters()])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("result", type=Path)
    ap.add_argument("--batch", type=int, required=True)
    ap.add_argument("--steps", type=int, required=True)
    ap.add_argument("--resume", type=Path)
    ap.add_argument("--out-base", type=Path)
    ap.add_argument("--save-every", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    ctx = init_distributed("cpu", timeout_s=300)
    if args.resume is not None:
        model = load_checkpoint(args.resume).model
    else:
        torch.manual_seed(0)
        model = E2DepthNet(ModelConfig(base_num_channels=4))
    if ctx.rank > 0:  # deliberately different: DDP must start every rank from rank 0's weights
        with torch.no_grad():
            for p in model.parameters():
                p.add_(0.1)
    out_dir = args.out_base / f"rank{ctx.rank}" if args.out_base is not None else None
    trainer = Trainer(model, config(args.batch, args.steps, args.save_every), out_dir=out_dir, dist=ctx)
    if args.resume is not None:
        assert trainer.load_optimizer(args.resume)

    def rank_spread() -> float:
        mine = flat_weights(trainer.model)
        if not ctx.distributed:
            return 0.0
        every = [torch.empty_like(mine) for _ in range(ctx.world_size)]
        dist.all_gather(every, mine)
        return max(float((w - every[0]).abs().max()) for w in every)

    record = {"initial_spread": rank_spread(), "losses": [], "spreads": [], "steps": []}

    def on_step(tr: Trainer, out: dict) -> None:
        record["losses"].append(out["loss"])
        record["spreads"].append(rank_spread())
        record["steps"].append(tr.step)

    trainer.fit(dataset(), on_step=on_step)
    if ctx.is_main:
        record["weights"] = flat_weights(trainer.model)
        record["world_size"] = ctx.world_size
        torch.save(record, args.result)
    ctx.shutdown()


if __name__ == "__main__":
    main()

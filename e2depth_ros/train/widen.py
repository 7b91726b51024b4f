"""``e2depth widen``: a trained checkpoint at k times the width, computing the same depth.

Why: training the official width (base 32) from scratch on two CPU cores costs days; a
wider copy of a trained base-16 network (Net2WiderNet, Chen et al. 2016) starts where the
narrow one stands, so a fine-tuning phase measures what the extra width buys on the same
data and schedule.  Every channel is copied ``factor`` times; each weight that reads a
copied channel is split among its copies in random shares that sum to one, so the function
is unchanged (up to float rounding) while the copies' gradients differ from the first step:
with equal shares they would stay copies for ever.

The channel layout is the official ``UNetRecurrent`` with ``skip_type: sum``: the
ConvLSTM's ``Gates`` conv reads ``[x | h]`` and writes ``[input | forget | output | cell]``,
each block widened in place.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

import torch
from torch import Tensor

from e2depth_ros.errors import ConfigError, E2DepthError
from e2depth_ros.model.checkpoint import LoadedCheckpoint, load_checkpoint, save_checkpoint
from e2depth_ros.model.config import ModelConfig
from e2depth_ros.model.network import E2DepthNet

__all__ = ["main", "widen_checkpoint", "widen_model"]

#: blocks of one channel axis: widths (in channels of the narrow network) of the runs that are
#: widened each on its own; None marks an axis that keeps its size (the input bins, the output)
Blocks = list[int] | None


def _axis_blocks(config: ModelConfig) -> dict[str, tuple[Blocks, Blocks]]:
    """Parameter name prefix -> (output blocks, input blocks) of its conv weight."""
    base, prefix = config.base_num_channels, "unetrecurrent."
    blocks: dict[str, tuple[Blocks, Blocks]] = {f"{prefix}head.conv2d": ([base], None)}
    for i in range(config.num_encoders):
        c_in, c_out = base * 2**i, base * 2 ** (i + 1)
        enc = f"{prefix}encoders.{i}"
        blocks[f"{enc}.conv.conv2d"] = ([c_out], [c_in])
        blocks[f"{enc}.recurrent_block.Gates"] = ([c_out] * 4, [c_out, c_out])
    top = base * 2**config.num_encoders
    for i in range(config.num_residual_blocks):
        for conv in ("conv1", "conv2"):
            blocks[f"{prefix}resblocks.{i}.{conv}"] = ([top], [top])
    for i in range(config.num_encoders):
        size = top // 2**i
        blocks[f"{prefix}decoders.{i}.conv2d"] = ([size // 2], [size])
    blocks[f"{prefix}pred.conv2d"] = (None, [base])
    return blocks


def _index(blocks: Blocks, factor: int, width: int) -> Tensor:
    """New channel -> narrow channel: each block tiled ``factor`` times in place."""
    if blocks is None:
        return torch.arange(width)
    parts, offset = [], 0
    for size in blocks:
        parts.append(offset + torch.arange(size * factor) % size)
        offset += size
    return torch.cat(parts)


def _shares(blocks: list[int], factor: int, shape: tuple[int, ...], spread: float, gen: torch.Generator) -> Tensor:
    """Per weight element, the share of its narrow input channel that this copy carries (copies sum to 1)."""
    raw = 1.0 + spread * (2.0 * torch.rand((factor, shape[0], sum(blocks), *shape[2:]), generator=gen) - 1.0)
    raw = raw / raw.sum(0, keepdim=True)
    parts, offset = [], 0
    for size in blocks:
        parts.append(torch.cat([raw[k, :, offset : offset + size] for k in range(factor)], dim=1))
        offset += size
    return torch.cat(parts, dim=1)


def widen_model(model: E2DepthNet, factor: int = 2, *, spread: float = 0.5, seed: int = 0) -> E2DepthNet:
    """``model`` at ``factor`` times ``base_num_channels`` with the same outputs (see the module doc).

    ``spread`` in [0, 1) sets how unequal the copies' shares may be: each is drawn from
    U(1 - spread, 1 + spread) and normalised; 0 gives equal shares (copies that never diverge).

    Raises ConfigError for a factor below 2, a spread outside [0, 1), or a layout other than
    ConvLSTM with summed skips, no normalisation and upsample-conv decoders (whose channel blocks are known here).
    """
    config = model.config
    if factor < 2:
        msg = f"the widening factor must be 2 or more, got {factor}"
        raise ConfigError(msg)
    if not 0.0 <= spread < 1.0:
        msg = f"the share spread must be in [0, 1), got {spread}"
        raise ConfigError(msg)
    layout = (config.recurrent_block_type, config.skip_type, config.norm, config.use_upsample_conv)
    if layout != ("convlstm", "sum", "none", True):
        msg = (
            "widening supports ConvLSTM, summed skips, no normalisation and upsample-conv decoders (the official "
            f"E2Depth layout); this model has {config.recurrent_block_type}, {config.skip_type}, norm {config.norm}, "
            f"use_upsample_conv {config.use_upsample_conv}"
        )
        raise ConfigError(msg)
    wide = E2DepthNet(dataclasses.replace(config, base_num_channels=config.base_num_channels * factor))
    gen = torch.Generator().manual_seed(seed)
    narrow_state, wide_state = model.state_dict(), wide.state_dict()
    layers = _axis_blocks(config)
    for prefix, (out_blocks, in_blocks) in layers.items():
        weight, bias = narrow_state[f"{prefix}.weight"], narrow_state[f"{prefix}.bias"]
        target = wide_state[f"{prefix}.weight"]
        rows = _index(out_blocks, factor, weight.shape[0])
        cols = _index(in_blocks, factor, weight.shape[1])
        new = weight[rows][:, cols]  # advanced indexing copies
        if in_blocks is not None:
            new *= _shares(in_blocks, factor, tuple(new.shape), spread, gen)
        if new.shape != target.shape:
            msg = f"{prefix}: widened to {tuple(new.shape)}, the wide network expects {tuple(target.shape)}"
            raise ConfigError(msg)
        wide_state[f"{prefix}.weight"] = new
        wide_state[f"{prefix}.bias"] = bias[rows]
    missing = set(wide_state) - {f"{p}.{w}" for p in layers for w in ("weight", "bias")}
    if missing:
        msg = f"parameters with no known channel layout: {sorted(missing)[:5]}"
        raise ConfigError(msg)
    wide.load_state_dict(wide_state, strict=True)
    return wide.train(model.training)


def widen_checkpoint(path: Path, factor: int = 2, *, spread: float = 0.5, seed: int = 0) -> LoadedCheckpoint:
    """The checkpoint at ``path`` widened; its camera and depth encoding kept, ``meta`` saying where it came from."""
    narrow = load_checkpoint(path)
    wide = widen_model(narrow.model, factor, spread=spread, seed=seed)
    meta = {
        "widened_from": {
            "path": narrow.path,
            "weights_sha256": narrow.sha256,
            "base_num_channels": narrow.config.base_num_channels,
            "factor": factor,
            "spread": spread,
            "seed": seed,
        }
    }
    return dataclasses.replace(narrow, model=wide, config=wide.config, meta=meta, sha256="")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="e2depth widen", description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", type=Path, help="the trained checkpoint to widen")
    p.add_argument("--out", type=Path, required=True, help="the widened checkpoint to write")
    p.add_argument("--factor", type=int, default=2, help="channel multiplier (2: base 16 -> the official 32)")
    p.add_argument("--spread", type=float, default=0.5, help="how unequal the copies' shares may be, in [0, 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the shares")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``e2depth widen``; returns the exit status."""
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        wide = widen_checkpoint(args.checkpoint, args.factor, spread=args.spread, seed=args.seed)
        sha = save_checkpoint(args.out, wide.model, encoding=wide.encoding, meta=wide.meta, camera=wide.camera)
    except E2DepthError as err:
        print(f"e2depth widen: {err}", file=sys.stderr)
        return 1
    params = sum(p.numel() for p in wide.model.parameters())
    print(
        f"{args.out}: base {wide.config.base_num_channels}, {params / 1e6:.2f} M parameters (weights sha256 {sha[:12]})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

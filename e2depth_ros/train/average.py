"""``e2depth average``: the mean of several checkpoints' weights, uniform or weighted, written as one checkpoint.

Why: with the small batches a CPU affords, validation of single checkpoints swings by
tens of percent from one save to the next; the mean of the last few checkpoints of one run
(stochastic weight averaging, Izmailov et al. 2018) sits in the middle of that basin and is
steadier than any one of them.  ``--weights`` leans the mean towards some inputs: a
candidate that helps on some data and hurts on other can be blended in at a small share
instead of all or nothing.  Every input must have the same architecture, depth
encoding and canonical camera; the output keeps the first one's, and its ``meta`` describes the
mean only: an input's own steps, losses and validation metrics would be wrong for it.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import sys
from pathlib import Path

import torch

from e2depth_ros.errors import ConfigError, E2DepthError
from e2depth_ros.model.checkpoint import LoadedCheckpoint, load_checkpoint, save_checkpoint

__all__ = ["average_checkpoints", "main"]

log = logging.getLogger(__name__)


def average_checkpoints(paths: list[Path], weights: list[float] | None = None) -> LoadedCheckpoint:
    """The first checkpoint with its weights replaced by the mean over ``paths`` (float64 sums).

    ``weights`` (one per path, positive, normalised to sum 1; None: uniform) make it a weighted mean.

    ``sha256`` is empty: the mean has no file yet (:func:`save_checkpoint` returns its hash).

    ``meta`` holds only ``averaged_from``: each input's path, share of the mean, training step,
    weights sha256, training command and dataset hashes (where it records them).
    Raises ConfigError when fewer than two are given, ``weights`` do not match them, or they differ in architecture,
    depth encoding or canonical focal length (a mean over different models is meaningless).
    Phases of one run may record different training sensor sizes; the first one's is kept.
    """
    if len(paths) < 2:
        msg = f"averaging needs at least two checkpoints, got {len(paths)}"
        raise ConfigError(msg)
    raw = _checked_weights(len(paths), weights)
    shares = [w / math.fsum(raw) for w in raw]
    loaded = [load_checkpoint(p) for p in paths]
    first = loaded[0]
    for other in loaded[1:]:
        for what, a, b in (
            ("architecture", first.config, other.config),
            ("depth encoding", first.encoding, other.encoding),
            ("camera", _focal(first), _focal(other)),
        ):
            if a != b:
                msg = f"{other.path}: {what} {b} differs from {first.path}'s {a}"
                raise ConfigError(msg)
    states = [c.model.state_dict() for c in loaded]
    mean = {}
    for key, ref in states[0].items():
        total = torch.zeros_like(ref, dtype=torch.float64)
        for weight, state in zip(raw, states, strict=True):
            total += weight * state[key].double()
        mean[key] = (total / math.fsum(raw)).to(ref.dtype)
    first.model.load_state_dict(mean)
    sources = [
        {
            "path": c.path,
            "share": share,
            "step": c.meta.get("steps"),
            "weights_sha256": c.sha256,
            "command": c.meta.get("command"),
            "dataset_json_sha256": (c.meta.get("data") or {}).get("dataset_json_sha256"),
        }
        for share, c in zip(shares, loaded, strict=True)
    ]
    return dataclasses.replace(first, meta={"averaged_from": sources}, sha256="")


def _checked_weights(count: int, weights: list[float] | None) -> list[float]:
    """``weights``, checked, or 1 for every input (the uniform mean, summed and divided as before weights existed)."""
    if weights is None:
        return [1.0] * count
    if len(weights) != count:
        msg = f"{len(weights)} weights for {count} checkpoints: give one per checkpoint"
        raise ConfigError(msg)
    if not all(math.isfinite(w) and w > 0 for w in weights):
        msg = f"weights must be positive finite numbers, got {weights}"
        raise ConfigError(msg)
    return list(weights)


def _focal(checkpoint: LoadedCheckpoint) -> float | None:
    """The camera the weights compute in: its focal length (the training sensor size is informational)."""
    return None if checkpoint.camera is None else checkpoint.camera.canonical_focal_px


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="e2depth average", description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoints", nargs="+", type=Path, help="two or more checkpoints of one architecture")
    p.add_argument("--out", type=Path, required=True, help="the averaged checkpoint to write")
    p.add_argument(
        "--weights",
        type=float,
        nargs="+",
        metavar="W",
        help="one positive weight per checkpoint, in their order (normalised to sum 1; default: uniform)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``e2depth average``; returns the exit status."""
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        merged = average_checkpoints(args.checkpoints, args.weights)
        sha = save_checkpoint(args.out, merged.model, encoding=merged.encoding, meta=merged.meta, camera=merged.camera)
    except E2DepthError as err:
        print(f"e2depth average: {err}", file=sys.stderr)
        return 1
    kind = "weighted mean" if args.weights else "mean"
    print(f"{args.out}: {kind} of {len(args.checkpoints)} checkpoints (weights sha256 {sha[:12]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``e2depth train``: train the recurrent network on simulator shards or MVSEC-layout bags.

Examples::

    e2depth simulate --out data/sim --sequences 8 --seconds 10 --seed 1
    e2depth train --data data/sim --out runs/small --steps 2000 --seq-len 8 --batch 2 \\
        --crop 112 --base-channels 16 --si-lambda 0.5
    e2depth train --data outdoor_day2.mcap --val-data outdoor_day1.mcap --out runs/mvsec \\
        --init E2DEPTH_si_grad_loss_mixed.pth.tar --device cuda --seq-len 40 --batch 20

Several processes (DistributedDataParallel; --batch is per process)::

    torchrun --nproc_per_node 2 -m e2depth_ros.train --data data/sim --out runs/ddp --batch 2 ...
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from e2depth_ros.camera import CameraSetup, ModelCamera
from e2depth_ros.camera.cli import add_camera_arguments
from e2depth_ros.errors import ConfigError, E2DepthError
from e2depth_ros.evaluation.bag import DEFAULT_DEPTH_TOPIC, DEFAULT_EVENTS_TOPIC, GroundTruthBag
from e2depth_ros.evaluation.runtime import torch_threads
from e2depth_ros.train.amp import AMP_CHOICES
from e2depth_ros.train.data import (
    ClipDataset,
    FrameSequence,
    InMemory,
    SequenceSource,
    load_bag_sequence,
    load_shard_sequences,
    shard_focal_px,
)
from e2depth_ros.train.progress import PROGRESS_CHOICES, resolve_progress
from e2depth_ros.train.sampling import ShareMix
from e2depth_ros.train.trainer import TrainConfig, Trainer

__all__ = ["build_parser", "is_bag", "load_sources", "main"]

log = logging.getLogger("e2depth.train")

_BAG_SUFFIXES = (".mcap", ".bag", ".db3")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="e2depth train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    data = p.add_argument_group("data")
    data.add_argument(
        "--data",
        nargs="+",
        required=True,
        type=Path,
        help="simulator roots (their train/ split) and/or bags (all frames)",
    )
    data.add_argument(
        "--val-data",
        nargs="*",
        type=Path,
        default=None,
        help="validation roots (val/ split) or bags; default: the val/ split of the --data roots",
    )
    data.add_argument(
        "--data-share",
        nargs="+",
        type=float,
        metavar="W",
        help="one weight per --data path: its share of each epoch's clips (normalised; "
        "default: every clip equally likely, so a path's share is its clip count's)",
    )
    data.add_argument(
        "--cache-dir",
        default="auto",
        help="voxel cache: 'auto' (a .e2depth_cache folder next to each data path, else ~/.cache), "
        "'off' (build every sequence in memory, as before the cache), or a directory",
    )
    data.add_argument(
        "--cache-verify",
        choices=("size", "full"),
        default="size",
        help="check cache entries by manifest, sizes and headers (size) or also every byte's sha256 (full)",
    )
    data.add_argument("--workers", type=int, default=0, help="DataLoader worker processes per rank (0 = in-process)")
    data.add_argument("--events-topic", default=DEFAULT_EVENTS_TOPIC, help="events topic in bags")
    data.add_argument("--depth-topic", default=DEFAULT_DEPTH_TOPIC, help="depth topic in bags")
    data.add_argument("--seq-len", type=int, default=8, help="unrolled frames per clip (official: 40)")
    data.add_argument("--clip-step", type=int, default=1, help="frames between clip starts (official: 1)")
    data.add_argument("--crop", type=int, default=112, help="random square crop in px (official 112; 0 = none)")
    data.add_argument("--scale", type=float, default=0.5, help="rescale after the crop (official 0.5 -> 56 px)")
    data.add_argument("--hflip", type=float, default=0.5, help="probability of a horizontal flip of a clip")
    data.add_argument(
        "--focal-jitter", type=float, default=0.0, help="zoom clips by U(1-j, 1+j): focal-length augmentation"
    )
    data.add_argument(
        "--supervise-from-motion",
        action="store_true",
        help="no loss on a clip's frames before the camera first moves in it (unobservable from a zero state)",
    )
    add_camera_arguments(p)
    model = p.add_argument_group("model")
    model.add_argument("--base-channels", type=int, default=32, help="base_num_channels (official 32)")
    model.add_argument("--num-bins", type=int, default=5, help="voxel-grid bins")
    model.add_argument("--resume", type=Path, help="continue from one of our checkpoints (+ its .optim file)")
    model.add_argument("--init", type=Path, help="initial weights from any checkpoint, e.g. an official .pth.tar")
    opt = p.add_argument_group("optimisation")
    opt.add_argument("--steps", type=int, default=1000, help="optimiser steps to run")
    opt.add_argument("--batch", type=int, default=2, help="clips per step (official 20)")
    opt.add_argument("--lr", type=float, default=1e-4, help="Adam learning rate (official 1e-4)")
    opt.add_argument(
        "--lr-cosine",
        type=int,
        nargs=2,
        metavar=("A", "B"),
        help="absolute steps: --lr up to step A, a half cosine down to --lr-min at step B (resume-safe)",
    )
    opt.add_argument("--lr-min", type=float, default=0.0, help="learning rate at the end of --lr-cosine")
    opt.add_argument("--grad-weight", type=float, default=0.25, help="weight of the gradient loss (official 0.25)")
    opt.add_argument(
        "--si-lambda",
        type=float,
        default=1.0,
        help="SI lambda (official 1.0 is fully scale invariant; < 1 also learns metric scale)",
    )
    opt.add_argument("--si-reduction", choices=("pooled", "per_sample"), default="pooled")
    opt.add_argument("--grad-reduction", choices=("sum", "mean"), default="sum")
    opt.add_argument("--tbptt", type=int, default=0, help="truncate BPTT every k steps (0 = full, official)")
    opt.add_argument("--clip-grad-norm", type=float, default=0.0, help="clip the gradient norm (0 = off)")
    opt.add_argument("--device", default="cpu", help="cpu or cuda[:N] (under torchrun: cuda, one GPU per rank)")
    opt.add_argument(
        "--amp",
        choices=AMP_CHOICES,
        default="off",
        help="mixed precision: off (fp32), bf16, fp16 (CUDA, with a grad scaler), auto (by device and CPU features)",
    )
    opt.add_argument("--channels-last", action="store_true", help="NHWC memory format (measure first: bench train)")
    opt.add_argument(
        "--compile", action="store_true", help="torch.compile the network (minutes of compiling before step 1)"
    )
    opt.add_argument(
        "--dist-timeout", type=float, default=3600.0, help="seconds ranks wait at a barrier for rank 0 (torchrun)"
    )
    opt.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch default)")
    opt.add_argument("--seed", type=int, default=0)
    run = p.add_argument_group("schedule")
    run.add_argument("--out", type=Path, required=True, help="output directory (checkpoints, summary.json)")
    run.add_argument("--log-every", type=int, default=10)
    run.add_argument("--val-every", type=int, default=0, help="validate every N steps (0 = at the end only)")
    run.add_argument("--val-frames", type=int, default=0, help="frames per validation sequence (0 = all)")
    run.add_argument(
        "--save-every",
        type=int,
        default=0,
        help="write checkpoint-stepNNNNNN.pt and refresh last.pt every N steps (a killed run loses at most N)",
    )
    run.add_argument(
        "--progress", choices=PROGRESS_CHOICES, default="auto", help="progress bar (terminal) or plain log lines"
    )
    run.add_argument("--tensorboard", action="store_true", help="also write TensorBoard event files to OUT/tensorboard")
    return p


def is_bag(path: Path) -> bool:
    """A bag file, or a rosbag2 directory (has metadata.yaml); anything else is a simulator root."""
    return path.suffix in _BAG_SUFFIXES or (path.is_dir() and (path / "metadata.yaml").is_file())


def load_sources(
    paths: list[Path],
    split: str,
    *,
    num_bins: int,
    events_topic: str,
    depth_topic: str,
    camera: CameraSetup | None = None,
    camera_info_topic: str = "/davis/left/camera_info",
    source_for: Callable[[Path], SequenceSource] | None = None,
) -> list[FrameSequence]:
    """Sequences of every path: the ``split`` of simulator roots, whole bags (through ``camera``).

    ``source_for(path)`` gives where the path's sequences are kept (a ``VoxelCache``);
    default: built in memory.
    """
    out: list[FrameSequence] = []
    for path in paths:
        if not path.exists():
            msg = f"training data {str(path)!r} does not exist"
            raise ConfigError(msg)
        source = source_for(path) if source_for is not None else InMemory()
        if is_bag(path):
            out.append(
                load_bag_sequence(
                    path,
                    events_topic=events_topic,
                    depth_topic=depth_topic,
                    num_bins=num_bins,
                    camera=camera,
                    camera_info_topic=camera_info_topic,
                    source=source,
                )
            )
        else:
            out.extend(load_shard_sequences(path, split, num_bins=num_bins, camera=camera, source=source))
    return out


def cache_sources(choice: str, verify: str) -> Callable[[Path], SequenceSource]:
    """``source_for`` of :func:`load_sources` for ``--cache-dir``: one ``VoxelCache`` per cache folder."""
    from e2depth_ros.train.cache import VoxelCache, default_cache_root

    if choice == "off":
        return lambda path: InMemory()
    caches: dict[Path, VoxelCache] = {}

    def fallback() -> Path:
        return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "e2depth_ros" / "voxels"

    def source_for(path: Path) -> SequenceSource:
        root = Path(choice) if choice != "auto" else default_cache_root(path)
        if choice == "auto":
            try:
                root.mkdir(parents=True, exist_ok=True)
                probe = root / f".write-probe-{os.getpid()}"
                probe.touch()
                probe.unlink()
            except OSError:
                log.warning("cannot write a voxel cache next to %s: using %s", path, fallback())
                root = fallback()
        if root not in caches:
            caches[root] = VoxelCache(root, verify=verify)
        return caches[root]

    source_for.caches = caches  # type: ignore[attr-defined]  # for the summary log line
    return source_for


def source_focals(paths: list[Path], split: str, *, camera_info_topic: str) -> list[float | None]:
    """Input focal length of every recording (shard meta.json, bag camera_info), without loading events."""
    out: list[float | None] = []
    for path in paths:
        if is_bag(path):
            with GroundTruthBag(path, depth_topic=None) as bag:
                out.append(bag.camera_focal_px(camera_info_topic))
        elif (path / split).is_dir():
            for meta in sorted((path / split).glob("seq_*/meta.json")):
                out.append(shard_focal_px(json.loads(meta.read_text())))
    return out


def training_camera(args: argparse.Namespace, checkpoint_camera: ModelCamera | None) -> ModelCamera | None:
    """The camera the model is trained in: --canonical-focal-px, else the initial checkpoint's, else the
    median focal length of the training data (None when that is unknown or the transform is off)."""
    if args.canonical_camera == "off":
        return checkpoint_camera
    if args.canonical_focal_px:
        return ModelCamera(args.canonical_focal_px, None, "e2depth train --canonical-focal-px")
    if checkpoint_camera is not None:
        return checkpoint_camera
    if args.focal_px:
        return ModelCamera(args.focal_px, None, "e2depth train --focal-px")
    focals = source_focals(args.data, "train", camera_info_topic=args.camera_info_topic)
    if not focals or any(f is None for f in focals):
        log.warning("the focal length of some training data is unknown: the model records no training camera")
        return None
    return ModelCamera(float(np.median(focals)), None, "median focal length of the training data")


def _file_sha(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _build_model(args: argparse.Namespace):
    from e2depth_ros.model import E2DepthNet, ModelConfig, load_checkpoint

    source = args.resume or args.init
    if source is not None:
        loaded = load_checkpoint(source)
        if loaded.config.num_bins != args.num_bins:
            msg = f"{source} has {loaded.config.num_bins} input bins, --num-bins is {args.num_bins}"
            raise ConfigError(msg)
        origin = {"path": str(source), "layout": loaded.layout, "sha256": loaded.sha256}
        return loaded.model, loaded.encoding, origin, loaded.camera
    from e2depth_ros.depth_encoding import DepthEncoding

    model = E2DepthNet(ModelConfig(num_bins=args.num_bins, base_num_channels=args.base_channels))
    return model, DepthEncoding(), None, None


def run(args: argparse.Namespace, argv: list[str]) -> dict:
    """Join the torchrun group if any, build everything from parsed arguments and train.

    Returns the trainer's summary (its ``validation`` is rank 0's; None on other ranks).
    """
    from e2depth_ros.train.distributed import init_distributed

    ctx = init_distributed(args.device, timeout_s=args.dist_timeout)
    if not ctx.is_main:  # one set of log lines per run: the other ranks say only what goes wrong
        logging.getLogger().setLevel(logging.WARNING)
    try:
        return _train(args, argv, ctx)
    finally:
        ctx.shutdown()


def _load_data(
    args: argparse.Namespace, setup: CameraSetup, ctx
) -> tuple[list[FrameSequence], list[int], list[FrameSequence]]:
    """Train sequences, the ``--data`` path index of each, and val sequences.

    Rank 0 builds missing cache entries first, the others then map them.
    """
    source_for = cache_sources(args.cache_dir, args.cache_verify)
    topics = {"events_topic": args.events_topic, "depth_topic": args.depth_topic}
    topics.update(camera=setup, camera_info_topic=args.camera_info_topic, source_for=source_for)
    if not ctx.is_main:
        ctx.barrier()
    per_path = [load_sources([path], "train", num_bins=args.num_bins, **topics) for path in args.data]
    train_seqs = [seq for seqs in per_path for seq in seqs]
    path_of = [i for i, seqs in enumerate(per_path) for _ in seqs]
    val_seqs: list[FrameSequence] = []
    if ctx.is_main:  # only rank 0 validates
        if args.val_data is None:
            roots = [p for p in args.data if not is_bag(p) and (p / "val").is_dir()]
            val_seqs = load_sources(roots, "val", num_bins=args.num_bins, **topics)
        else:
            val_seqs = load_sources(args.val_data, "val", num_bins=args.num_bins, **topics)
        ctx.barrier()
    for root, cache in getattr(source_for, "caches", {}).items():
        counts: dict[str, int] = {}
        for _, what in cache.events:
            counts[what.split(" ")[0]] = counts.get(what.split(" ")[0], 0) + 1
        log.info("voxel cache %s: %s", root, ", ".join(f"{n} {k}" for k, n in sorted(counts.items())) or "unused")
    return train_seqs, path_of, val_seqs


def share_mix(args: argparse.Namespace, dataset: ClipDataset, path_of: list[int]) -> ShareMix | None:
    """``--data-share`` as a :class:`ShareMix` over the dataset's clips (None without it)."""
    if args.data_share is None:
        return None
    groups = [path_of[seq] for seq, _ in dataset.index]
    mix = ShareMix(groups, args.data_share, names=[str(p) for p in args.data])
    for line in mix.describe():
        log.info("data share of %s", line)
    return mix


def _train(args: argparse.Namespace, argv: list[str], ctx) -> dict:
    if args.data_share is not None and len(args.data_share) != len(args.data):
        msg = f"--data-share needs one weight per --data path: {len(args.data)} paths, {len(args.data_share)} weights"
        raise ConfigError(msg)
    torch.manual_seed(args.seed)
    model, encoding, origin, checkpoint_camera = _build_model(args)
    model_camera = training_camera(args, checkpoint_camera)
    setup = CameraSetup.resolve(
        mode=args.canonical_camera,
        model=model_camera,
        focal_px=args.focal_px,
        focal_source="--focal-px",
        splat=args.splat,
    )
    log.info("training camera: %s", model_camera)
    train_seqs, path_of, val_seqs = _load_data(args, setup, ctx)
    if not train_seqs:
        msg = f"no training sequences found in {[str(p) for p in args.data]}"
        raise ConfigError(msg)
    if model_camera is not None:
        h, w = train_seqs[0].depth_m.shape[1:]
        model_camera = ModelCamera(model_camera.canonical_focal_px, (w, h), model_camera.source)
    dataset = ClipDataset(
        train_seqs,
        seq_len=args.seq_len,
        crop=args.crop or None,
        scale=args.scale,
        step=args.clip_step,
        hflip_p=args.hflip,
        encoding=encoding,
        seed=args.seed,
        multiple=model.config.pad_multiple,
        focal_jitter=args.focal_jitter,
        supervise_from_motion=args.supervise_from_motion,
    )
    mix = share_mix(args, dataset, path_of)
    config = TrainConfig(
        steps=args.steps,
        batch=args.batch,
        lr=args.lr,
        lr_cosine=tuple(args.lr_cosine) if args.lr_cosine else None,
        lr_min=args.lr_min,
        grad_weight=args.grad_weight,
        si_lambda=args.si_lambda,
        si_reduction=args.si_reduction,
        grad_reduction=args.grad_reduction,
        tbptt=args.tbptt,
        clip_grad_norm=args.clip_grad_norm,
        log_every=args.log_every,
        val_every=args.val_every,
        val_frames=args.val_frames,
        save_every=args.save_every,
        seed=args.seed,
        device=args.device,
        amp=args.amp,
        workers=args.workers,
        channels_last=args.channels_last,
        compile=args.compile,
    )
    datasets = {}
    for p in args.data + (args.val_data or []):
        if not is_bag(p) and (p / "dataset.json").is_file():
            datasets[str(p)] = _file_sha(p / "dataset.json")
    provenance = {
        "data": {
            "train": [s.name for s in train_seqs],
            "val": [s.name for s in val_seqs],
            "train_frames": sum(len(s) for s in train_seqs),
            "dataset_json_sha256": datasets,
            "seq_len": args.seq_len,
            "crop": args.crop,
            "scale": args.scale,
            "focal_jitter": args.focal_jitter,
            "supervise_from_motion": args.supervise_from_motion,
            "data_share": None if mix is None else dict(zip(mix.names, mix.shares, strict=True)),
            "camera": [s.meta.get("camera") for s in train_seqs],
        },
        "init": origin,
        "command": ["e2depth", "train", *argv],
    }
    provenance["data"]["world_size"] = ctx.world_size
    trainer = Trainer(
        model,
        config,
        encoding=encoding,
        out_dir=args.out,
        provenance=provenance,
        camera=model_camera,
        dist=ctx,
        progress=resolve_progress(args.progress),
        tensorboard=args.tensorboard,
    )
    if args.resume is not None and trainer.load_optimizer(args.resume):
        log.info("resumed optimiser state at step %d from %s", trainer.step, args.resume)
    log.info(
        "training %s on %d clips of %d frames at %s px (%d train / %d val sequences), %d rank(s) x batch %d, amp %s",
        model.config,
        len(dataset),
        args.seq_len,
        dataset.output_size(),
        len(train_seqs),
        len(val_seqs),
        ctx.world_size,
        args.batch,
        trainer.amp.mode,
    )
    return trainer.fit(dataset, val_sequences=val_seqs, mix=mix)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``e2depth train`` / ``ros2 run e2depth_ros train``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        with torch_threads(args.threads):
            summary = run(args, argv)
    except (E2DepthError, FloatingPointError) as err:
        print(f"e2depth train: error: {err}", file=sys.stderr)
        return 1
    if os.environ.get("RANK", "0") != "0":
        return 0
    val = summary.get("validation")
    line = f"trained {summary['steps']} steps; checkpoint {args.out / 'last.pt'}"
    if val:
        m = val["metric"]["all"]
        line += f"; validation abs_rel {m['abs_rel']:.4f} rmse {m['rmse']:.3f} m delta1 {m['delta1']:.3f}"
    print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())

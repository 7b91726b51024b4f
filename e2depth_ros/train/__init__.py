"""Offline training: losses, unrolled-clip datasets and the BPTT trainer behind ``e2depth train``.

Data come from simulator shards or MVSEC-layout bags through the same windowing and
voxel objects as the node, kept in a memory-mapped on-disk cache (``cache``); the
trainer runs one process or torchrun ranks (``distributed``, ``sampling``), optionally in
mixed precision (``amp``), shows and records its progress (``monitor``) and writes
resumable checkpoints with ``save_checkpoint``.
"""

from e2depth_ros.train.data import ClipDataset, FrameSequence, load_bag_sequence, load_shard_sequences
from e2depth_ros.train.losses import SIGradLoss, multi_scale_gradient_loss, scale_invariant_loss
from e2depth_ros.train.trainer import TrainConfig, Trainer

__all__ = [
    "ClipDataset",
    "FrameSequence",
    "SIGradLoss",
    "TrainConfig",
    "Trainer",
    "load_bag_sequence",
    "load_shard_sequences",
    "multi_scale_gradient_loss",
    "scale_invariant_loss",
]

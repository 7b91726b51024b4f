"""Training data: frame-synchronised voxel sequences and unrolled clips of them.

A :class:`FrameSequence` holds one voxel grid per ground-truth depth frame, made by
the same objects as the node and replay (``FrameSyncWindower`` -> ``VoxelGridBuilder``,
windows ``(previous stamp, this stamp]``), from simulator shards or from a bag.
:class:`ClipDataset` cuts overlapping clips of ``seq_len`` frames (official
``SequenceSynchronizedFramesEventsDataset``: window i = frames ``[i*step, i*step+L)``)
and applies one random crop + horizontal flip to the whole clip, then an optional
bilinear rescale (``align_corners=True``, official ``scale_factor``; it smears NaN in the
target exactly like the official code, and smeared pixels are masked by the loss).

Recordings of any sensor go through the pipeline's canonical-camera stage when a
:class:`~e2depth_ros.camera.CameraSetup` is given: the voxel grids are built in the
canonical camera's grid and the depth targets resampled to it (NaN-aware, in log
depth), so simulator data and bags of different focal lengths train one model.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from torch.nn import functional as F  # noqa: N812 - the usual torch alias

from e2depth_ros.camera import CameraSetup, CanonicalCamera, voxel_builder
from e2depth_ros.depth_encoding import DepthEncoding
from e2depth_ros.errors import BagError, ConfigError
from e2depth_ros.evaluation.frame_windows import FrameWindows
from e2depth_ros.evaluation.standstill import leading_still, still_frames
from e2depth_ros.types import EventBatch

__all__ = [
    "ClipDataset",
    "FrameSequence",
    "load_bag_sequence",
    "load_shard_sequences",
    "sequence_from_events",
    "shard_focal_px",
    "voxelize_frames",
]

log = logging.getLogger(__name__)

#: ``allocate(name, shape, dtype)``: where a loader puts a big array (memory, or a cache file)
Allocator = Callable[[str, tuple[int, ...], np.dtype], np.ndarray]


def allocate_in_memory(name: str, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
    """The default :data:`Allocator`: a zeroed in-memory array."""
    return np.zeros(shape, dtype)


class SequenceStorage(Protocol):
    """Backing files of a memory-mapped :class:`FrameSequence` (see :mod:`e2depth_ros.train.cache`)."""

    def open(self) -> dict[str, np.ndarray]: ...

    def release(self, frames: slice | None = None) -> None: ...


@dataclass
class FrameSequence:
    """One recording at ground-truth rate.

    Attributes:
        name: where it came from (shard directory or bag path).
        voxels: (F, B, H, W) float32 normalised voxel grids, one per depth frame.
        depth_m: (F, H, W) float32 ground truth in metres, NaN = invalid.
        stamps_ns: (F,) int64 depth stamps (event time).
        meta: free-form description (simulator parameters, topics).
        storage: the cache files when the arrays are memory-mapped (None: in memory).
    """

    name: str
    voxels: np.ndarray
    depth_m: np.ndarray
    stamps_ns: np.ndarray
    meta: dict = field(default_factory=dict)
    storage: SequenceStorage | None = field(default=None, repr=False, compare=False)

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])

    def release(self, frames: slice | None = None) -> None:
        """Drop mapped pages of ``frames`` (all: None) from this process's resident set.

        Pages of a read-only file mapping count in RSS until the process unmaps them,
        so without this a worker's RSS would grow with every frame it ever read.
        """
        if self.storage is not None:
            self.storage.release(frames)

    def __getstate__(self) -> dict:
        """Mapped sequences pickle as their file names (a spawned DataLoader worker maps them anew)."""
        state = dict(self.__dict__)
        if self.storage is not None:
            state.update(voxels=None, depth_m=None, stamps_ns=None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self.storage is not None:
            arrays = self.storage.open()
            self.voxels, self.depth_m, self.stamps_ns = arrays["voxels"], arrays["depth_m"], arrays["stamps_ns"]


def voxelize_frames(
    events: EventBatch,
    stamps_ns: np.ndarray,
    *,
    num_bins: int = 5,
    camera: CanonicalCamera | None = None,
    allocate: Allocator = allocate_in_memory,
) -> np.ndarray:
    """(F, B, H, W) grids of the windows ``(stamps[i-1], stamps[i]]`` (the first one: one frame period).

    With ``camera`` the grids are the canonical camera's (network size), as in the pipeline.
    ``allocate`` gives the output array (zeroed), e.g. a cache file, so that a long
    recording's grids need not fit in memory.

    Uses the pipeline's own windowing (:class:`~e2depth_ros.evaluation.frame_windows.FrameWindows`,
    shared with ``replay --sync frames``) and ``VoxelGridBuilder`` so that training sees
    exactly the grids that replay computes.  A frame without events gets an all-zero grid.
    """
    clock = FrameWindows(stamps_ns)
    builder = voxel_builder(num_bins, events.width, events.height, camera)
    grids = allocate("voxels", (clock.stamps.size, num_bins, builder.height, builder.width), np.dtype(np.float32))
    index = {int(s): i for i, s in enumerate(clock.stamps)}
    for window in clock.push(events) + clock.flush():
        i = index.get(clock.frame_stamp(window))
        if i is not None and len(window.events):
            grids[i], _ = builder.build(window)
    return grids


def sequence_from_events(
    name: str,
    events: EventBatch,
    depth_m: np.ndarray,
    stamps_ns: np.ndarray,
    *,
    num_bins: int = 5,
    meta: dict | None = None,
    camera: CameraSetup | None = None,
    allocate: Allocator = allocate_in_memory,
) -> FrameSequence:
    """Voxelise one recording and check that depth frames and events agree on geometry.

    ``camera`` (with the recording's input focal length set) maps it into the canonical
    camera; ``meta["camera"]`` then records the transform.  ``allocate`` places the grids
    (see :func:`voxelize_frames`).
    """
    depth = np.asarray(depth_m, dtype=np.float32)
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if depth.ndim != 3 or depth.shape[0] != stamps.shape[0]:
        msg = f"{name}: depth {depth.shape} and stamps {stamps.shape} disagree (expected (F, H, W) and (F,))"
        raise ConfigError(msg)
    if depth.shape[1:] != (events.height, events.width):
        msg = f"{name}: depth frames {depth.shape[1:]} vs event sensor {(events.height, events.width)}"
        raise ConfigError(msg)
    if stamps.size and np.any(np.diff(stamps) <= 0):
        msg = f"{name}: depth stamps are not strictly increasing"
        raise ConfigError(msg)
    meta = dict(meta or {})
    canonical = camera.for_sensor(events.width, events.height) if camera is not None else None
    if camera is not None:
        meta["camera"] = camera.describe(events.width, events.height)
    if canonical is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.exp(canonical.to_network(np.log(depth))).astype(np.float32)
    voxels = voxelize_frames(events, stamps, num_bins=num_bins, camera=canonical, allocate=allocate)
    return FrameSequence(name, voxels, depth, stamps, meta)


def _with_focal(camera: CameraSetup | None, focal_px: float | None, source: str) -> CameraSetup | None:
    """The setup for one recording: a focal length set on the setup (an override) wins."""
    if camera is None or camera.input_focal_px is not None:
        return camera
    return camera.with_input(focal_px, source)


#: how frames get their events; part of every cache key (changing the rule must invalidate caches)
WINDOW_RULE = "FrameWindows: (previous stamp, this stamp], first window one median period"


def voxel_settings(num_bins: int, camera: CameraSetup | None, **extra: object) -> dict:
    """Every setting that changes a sequence's arrays besides its source files (the cache key).

    The recording's own input focal length is not included: it comes from the source
    (meta.json, camera_info), whose bytes are hashed; an override set on ``camera`` is.
    """
    cam = None
    if camera is not None:
        cam = {
            "mode": camera.mode,
            "canonical_focal_px": camera.model.canonical_focal_px if camera.model else None,
            "input_focal_px_override": camera.input_focal_px,
            "splat": camera.splat,
        }
    return {"num_bins": num_bins, "normalize": True, "window_rule": WINDOW_RULE, "camera": cam, **extra}


class SequenceSource(Protocol):
    """Where built sequences live: :class:`InMemory` (build every time) or a ``VoxelCache``."""

    def get(
        self, name: str, files: list[Path], settings: dict, build: Callable[[Allocator], FrameSequence]
    ) -> FrameSequence: ...


class InMemory:
    """Build each sequence in memory on every load (no cache; the behaviour before the cache existed)."""

    def get(
        self, name: str, files: list[Path], settings: dict, build: Callable[[Allocator], FrameSequence]
    ) -> FrameSequence:
        return build(allocate_in_memory)


def shard_dirs(root: str | Path, split: str) -> list[Path]:
    """Shard directories of one split (``<root>/<split>/seq_*`` with a meta.json), in name order,
    as :func:`e2depth_ros.sim.shards.iter_sequences` visits them, without loading them."""
    from e2depth_ros.sim.shards import META_FILE, SPLITS

    if split not in SPLITS:
        msg = f"split must be one of {SPLITS}, got {split!r}"
        raise ConfigError(msg)
    base = Path(root) / split
    return sorted(p for p in base.iterdir() if (p / META_FILE).is_file()) if base.is_dir() else []


def load_shard_sequences(
    root: str | Path,
    split: str,
    *,
    num_bins: int = 5,
    camera: CameraSetup | None = None,
    source: SequenceSource | None = None,
) -> list[FrameSequence]:
    """All simulator shards of ``root/<split>/`` (``e2depth simulate --format shards``).

    The input focal length of each shard is its ``meta.json`` ``fx``/``fy``.  ``source``
    (default :class:`InMemory`) may be a ``VoxelCache``: a shard is then loaded and
    voxelised only when its cache entry is missing or stale.
    """
    import json

    from e2depth_ros.sim.shards import DEPTH_FILE, EVENTS_FILE, META_FILE, load_sequence

    source = source or InMemory()
    settings = voxel_settings(num_bins, camera)
    out = []
    for directory in shard_dirs(root, split):
        meta = json.loads((directory / META_FILE).read_text())
        setup = _with_focal(camera, shard_focal_px(meta), "simulator meta.json")

        def build(allocate: Allocator, directory: Path = directory, setup: CameraSetup | None = setup) -> FrameSequence:
            seq = load_sequence(directory)
            return sequence_from_events(
                str(directory), seq.events, seq.depth_m, seq.stamps_ns,
                num_bins=num_bins, meta=seq.meta, camera=setup, allocate=allocate,
            )  # fmt: skip

        files = [directory / EVENTS_FILE, directory / DEPTH_FILE, directory / META_FILE]
        out.append(source.get(str(directory), files, settings, build))
    log.info("loaded %d %s sequences from %s (%d frames)", len(out), split, root, sum(len(s) for s in out))
    return out


def shard_focal_px(meta: dict) -> float | None:
    """Focal length (px) recorded in a simulator shard's metadata, if any."""
    fx, fy = meta.get("fx"), meta.get("fy", meta.get("fx"))
    return 0.5 * (float(fx) + float(fy)) if fx else None


def bag_files(path: Path) -> list[Path]:
    """The files whose bytes make a bag: the file itself, or every file of a rosbag2 directory,
    and those of the ``*_gt`` bag beside a ``*_data`` one (where its depth may come from)."""
    from e2depth_ros.evaluation.bag import ground_truth_sibling

    def files(bag: Path) -> list[Path]:
        return sorted(p for p in bag.iterdir() if p.is_file()) if bag.is_dir() else [bag]

    sibling = ground_truth_sibling(path)
    return files(path) + (files(sibling) if sibling is not None else [])


def load_bag_sequence(
    path: str | Path,
    *,
    events_topic: str,
    depth_topic: str,
    num_bins: int = 5,
    camera: CameraSetup | None = None,
    camera_info_topic: str = "/davis/left/camera_info",
    source: SequenceSource | None = None,
) -> FrameSequence:
    """One bag (MVSEC layout) decoded with our decoders, voxelised at the depth stamps.

    The input focal length comes from ``camera_info_topic`` unless ``camera`` sets one.
    With a ``VoxelCache`` as ``source`` the bag is read only when its entry is missing or stale.
    """
    path = Path(path)
    topics = {"events_topic": events_topic, "depth_topic": depth_topic, "camera_info_topic": camera_info_topic}
    settings = voxel_settings(num_bins, camera, **topics)

    def build(allocate: Allocator) -> FrameSequence:
        return _read_bag(path, num_bins=num_bins, camera=camera, allocate=allocate, **topics)

    return (source or InMemory()).get(str(path), bag_files(path), settings, build)


def _read_bag(
    path: Path,
    *,
    events_topic: str,
    depth_topic: str,
    num_bins: int,
    camera: CameraSetup | None,
    camera_info_topic: str,
    allocate: Allocator,
) -> FrameSequence:
    import msg_adapters
    from e2depth_ros.evaluation.bag import DepthImage, GroundTruthBag

    batches: list[EventBatch] = []
    frames: list[DepthImage] = []
    with GroundTruthBag(path, events_topic=events_topic, depth_topic=depth_topic) as bag:
        if camera is not None and camera.input_focal_px is None:
            camera = camera.with_input(bag.camera_focal_px(camera_info_topic), f"bag {camera_info_topic}")
        decoder = msg_adapters.StreamDecoder(bag.events_type)
        for item in bag.stream():
            if isinstance(item, DepthImage):
                frames.append(item)
            else:
                batches.append(decoder.decode(item.raw))
    batches = [b for b in batches if len(b)]
    if not batches or not frames:
        msg = f"bag {str(path)!r} has no events or no depth frames on {events_topic!r} / {depth_topic!r}"
        raise BagError(msg)
    frames.sort(key=lambda f: f.stamp_ns)
    events = EventBatch.concat(batches)
    depth = np.stack([f.depth_m for f in frames])
    stamps = np.asarray([f.stamp_ns for f in frames], np.int64)
    meta = {"bag": str(path), "events_topic": events_topic, "depth_topic": depth_topic}
    return sequence_from_events(
        str(path), events, depth, stamps, num_bins=num_bins, meta=meta, camera=camera, allocate=allocate
    )


class ClipDataset(torch.utils.data.Dataset):
    """Clips of ``seq_len`` consecutive frames with one crop/flip for the whole clip.

    Items are ``{"voxels": (L, B, h, w), "target": (L, 1, h, w) log depth with NaN}``
    float32 tensors, ``h = w = round(crop * scale)``.  ``train=False`` gives the
    official validation transform (centre crop, no flip).  ``focal_jitter`` j > 0 zooms
    each training clip by a factor in ``[1 - j, 1 + j]`` (a crop of ``crop / zoom`` px
    resized to ``crop``), as if the focal length were off by that much.
    ``supervise_from_motion`` masks the targets (NaN) of a clip's frames before its first
    moving one (:mod:`~e2depth_ros.evaluation.standstill`): their depth is unobservable from a
    zero state.
    """

    def __init__(
        self,
        sequences: Iterable[FrameSequence],
        *,
        seq_len: int,
        crop: int | None = 112,
        scale: float = 0.5,
        step: int = 1,
        train: bool = True,
        hflip_p: float = 0.5,
        encoding: DepthEncoding | None = None,
        seed: int = 0,
        multiple: int = 8,
        focal_jitter: float = 0.0,
        supervise_from_motion: bool = False,
    ) -> None:
        self.sequences = list(sequences)
        if not 0.0 <= focal_jitter < 0.5:
            msg = f"focal_jitter must be in [0, 0.5), got {focal_jitter}"
            raise ConfigError(msg)
        self.focal_jitter = focal_jitter
        if seq_len < 1 or step < 1:
            msg = f"seq_len and step must be >= 1, got {seq_len} and {step}"
            raise ConfigError(msg)
        if not 0 < scale <= 1:
            msg = f"scale must be in (0, 1], got {scale}"
            raise ConfigError(msg)
        self.seq_len, self.crop, self.scale, self.train, self.hflip_p = seq_len, crop, scale, train, hflip_p
        self.encoding = encoding or DepthEncoding()
        self.seed = seed
        self.epoch = 0
        for seq in self.sequences:
            h, w = seq.depth_m.shape[1:]
            if crop is not None and (crop > h or crop > w):
                msg = f"crop {crop} px does not fit sequence {seq.name} of {w}x{h} px"
                raise ConfigError(msg)
        out = self.output_size()
        if any(s % multiple for s in out):
            msg = f"training size {out} (crop {crop} x scale {scale}) must be a multiple of {multiple} (2^num_encoders)"
            raise ConfigError(msg)
        self.index = [
            (si, start) for si, seq in enumerate(self.sequences) for start in range(0, len(seq) - seq_len + 1, step)
        ]
        if not self.index:
            msg = f"no sequence has {seq_len} frames (lengths {[len(s) for s in self.sequences]})"
            raise ConfigError(msg)
        #: per sequence, the frames the camera stood still for (None: every frame supervised)
        self.still = [still_frames(seq.depth_m) for seq in self.sequences] if supervise_from_motion else None

    def output_size(self) -> tuple[int, int]:
        """(h, w) of the tensors handed to the network."""
        if self.crop is not None:
            h = w = self.crop
        else:
            h, w = self.sequences[0].depth_m.shape[1:]
        return round(h * self.scale), round(w * self.scale)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, item: int | tuple[int, int, int]) -> dict[str, torch.Tensor]:
        """Clip ``item``; or ``(item, epoch, slot)`` from a :class:`~e2depth_ros.train.sampling.ClipSampler`,
        whose augmentation is keyed by the slot in the epoch's order (the same for any number of ranks)."""
        if isinstance(item, tuple):
            item, epoch, slot = item
            rng = np.random.default_rng((self.seed, epoch, slot, 1))
        else:
            rng = np.random.default_rng((self.seed, self.epoch, item))
        si, start = self.index[item]
        seq = self.sequences[si]
        h, w = seq.depth_m.shape[1:]
        ch, cw = (self.crop, self.crop) if self.crop is not None else (h, w)
        zoomed = False
        if self.train and self.focal_jitter > 0:
            zoom = 1.0 + float(rng.uniform(-self.focal_jitter, self.focal_jitter))
            ch, cw = min(h, max(8, round(ch / zoom))), min(w, max(8, round(cw / zoom)))
            zoomed = True
        if self.train:
            top, left = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
            flip = bool(rng.random() < self.hflip_p)
        else:
            top, left, flip = (h - ch) // 2, (w - cw) // 2, False
        rows, cols = slice(top, top + ch), slice(left, left + cw)
        frames = slice(start, start + self.seq_len)
        voxels = torch.from_numpy(np.array(seq.voxels[frames, :, rows, cols], dtype=np.float32))  # a copy
        target = torch.from_numpy(self.encoding.to_log(seq.depth_m[frames, rows, cols]).astype(np.float32))[:, None]
        if self.still is not None:
            target[: leading_still(self.still[si], start, self.seq_len)] = float("nan")
        seq.release()  # all of it: the kernel maps neighbouring pages too (fault-around); ~0.04 ms for 2 GB
        if flip:
            voxels, target = voxels.flip(-1), target.flip(-1)
        if self.scale != 1 or zoomed:
            size = self.output_size()
            voxels = F.interpolate(voxels, size=size, mode="bilinear", align_corners=True)
            target = F.interpolate(target, size=size, mode="bilinear", align_corners=True)
        return {"voxels": voxels.contiguous(), "target": target.contiguous()}

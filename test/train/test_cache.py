"""The on-disk voxel cache: built once, reused, rebuilt on any change or damage; bounded memory."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from e2depth_ros.camera import CameraSetup, ModelCamera
from e2depth_ros.sim.shards import write_sequence
from e2depth_ros.train.cache import VoxelCache
from e2depth_ros.train.data import ClipDataset, FrameSequence, load_shard_sequences
from e2depth_ros.types import EventBatch

W, H, F, PERIOD = 48, 32, 8, 50_000_000
T0 = 10**18
PROBE = Path(__file__).with_name("rss_probe.py")


def _write_shard(root: Path, depth_m: float = 10.0) -> Path:
    rng = np.random.default_rng(0)
    stamps = T0 + PERIOD * np.arange(1, F + 1, dtype=np.int64)
    t = np.sort(rng.integers(T0, stamps[-1] + 1, 3000)).astype(np.int64)
    events = EventBatch(
        rng.integers(0, W, t.size).astype(np.uint16), rng.integers(0, H, t.size).astype(np.uint16), t,
        np.where(rng.random(t.size) < 0.5, 1, -1).astype(np.int8), W, H, "cam",
    )  # fmt: skip
    depth = np.full((F, H, W), depth_m, np.float32)
    depth[:, :2] = np.nan
    meta = {"width": W, "height": H, "fx": 40.0, "fy": 40.0, "frame_id": "cam"}
    return write_sequence(root / "train" / "seq_000", events, depth, stamps, meta)


@pytest.fixture
def root(tmp_path: Path) -> Path:
    _write_shard(tmp_path / "data")
    return tmp_path / "data"


def _assert_same(a: FrameSequence, b: FrameSequence) -> None:
    np.testing.assert_array_equal(a.voxels, b.voxels)
    np.testing.assert_array_equal(a.depth_m, b.depth_m)
    np.testing.assert_array_equal(a.stamps_ns, b.stamps_ns)
    assert a.name == b.name and a.meta == b.meta


def _no_loading(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(path):
        raise AssertionError(f"shard {path} was loaded although its cache entry is valid")

    monkeypatch.setattr("e2depth_ros.sim.shards.load_sequence", refuse)


def test_built_once_then_mapped_and_equal_to_the_in_memory_build(
    root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (reference,) = load_shard_sequences(root, "train")
    cache = VoxelCache(tmp_path / "cache")
    (built,) = load_shard_sequences(root, "train", source=cache)
    assert [e for _, e in cache.events] == ["built"]
    _assert_same(built, reference)
    assert built.storage is not None and not built.voxels.flags.writeable  # mapped read-only, not a copy

    _no_loading(monkeypatch)
    again = VoxelCache(tmp_path / "cache")
    (hit,) = load_shard_sequences(root, "train", source=again)
    assert [e for _, e in again.events] == ["hit"]
    _assert_same(hit, reference)
    # a spawned DataLoader worker gets the file names, not the arrays, and maps them anew
    blob = pickle.dumps(hit)
    assert len(blob) < hit.voxels.nbytes / 4
    _assert_same(pickle.loads(blob), reference)
    item = ClipDataset([hit], seq_len=3, crop=16, scale=1.0)[(2, 0, 5)]
    torch.testing.assert_close(
        item["voxels"], ClipDataset([reference], seq_len=3, crop=16, scale=1.0)[(2, 0, 5)]["voxels"]
    )


def test_a_changed_setting_or_source_gets_its_own_entry(root: Path, tmp_path: Path) -> None:
    cache = VoxelCache(tmp_path / "cache")
    (base,) = load_shard_sequences(root, "train", source=cache)
    (bins3,) = load_shard_sequences(root, "train", num_bins=3, source=cache)
    assert bins3.voxels.shape[1] == 3 and base.voxels.shape[1] == 5
    camera = CameraSetup(model=ModelCamera(30.0))  # canonical camera at 3/4 of the shard's focal length
    (canonical,) = load_shard_sequences(root, "train", camera=camera, source=cache)
    assert canonical.voxels.shape[-2:] == (H * 3 // 4, W * 3 // 4)
    (splat,) = load_shard_sequences(
        root, "train", camera=CameraSetup(model=ModelCamera(30.0), splat="nearest"), source=cache
    )
    assert not np.array_equal(splat.voxels, canonical.voxels)
    assert [e for _, e in cache.events] == ["built"] * 4
    _write_shard(tmp_path / "data", depth_m=30.0)  # same paths, new bytes
    (changed,) = load_shard_sequences(root, "train", source=cache)
    assert cache.events[-1][1] == "built" and np.nanmax(changed.depth_m) == 30.0
    assert len([p for p in (tmp_path / "cache").iterdir() if p.is_dir()]) == 5


@pytest.mark.parametrize("damage", ["truncate", "manifest", "flip"])
def test_a_damaged_entry_is_detected_and_rebuilt(root: Path, tmp_path: Path, damage: str) -> None:
    (reference,) = load_shard_sequences(root, "train")
    cache = VoxelCache(tmp_path / "cache", verify="full" if damage == "flip" else "size")
    load_shard_sequences(root, "train", source=cache)
    (entry,) = [p for p in (tmp_path / "cache").iterdir() if p.is_dir()]
    voxels = entry / "voxels.npy"
    if damage == "truncate":
        os.truncate(voxels, voxels.stat().st_size - 100)
    elif damage == "manifest":  # a build killed before its manifest was written
        (entry / "manifest.json").unlink()
    else:
        data = bytearray(voxels.read_bytes())
        data[-5] ^= 0xFF
        voxels.write_bytes(bytes(data))
    (rebuilt,) = load_shard_sequences(root, "train", source=cache)
    assert cache.events[-1][1].startswith("rebuilt (corrupted")
    _assert_same(rebuilt, reference)
    assert {"truncate": "truncated", "manifest": "manifest.json", "flip": "sha256"}[damage] in cache.events[-1][1]


def test_peak_rss_stays_bounded_over_a_dataset_three_times_the_limit(tmp_path: Path) -> None:
    """210 MB of voxel grids against a 64 MiB budget: an epoch in-process and one with two workers.

    Measured here: about 20 MB of growth each; with ``FrameSequence.release`` disabled,
    155-210 MB (the mapped pages a process has read stay in its RSS).
    """
    limit = 64 * 2**20
    frames, side = 640, 128
    source = tmp_path / "source.bin"
    source.write_bytes(b"a recording")
    settings = {"probe": 1}

    def build(allocate):
        voxels = allocate("voxels", (frames, 5, side, side), np.dtype(np.float32))
        rng = np.random.default_rng(0)
        for i in range(frames):
            voxels[i] = rng.random((5, side, side), dtype=np.float32) - 0.5
        depth = np.full((frames, side, side), 12.0, np.float32)
        return FrameSequence("big", voxels, depth, np.arange(frames, dtype=np.int64) * PERIOD)

    cache = VoxelCache(tmp_path / "cache")
    seq = cache.get("big", [source], settings, build)
    size = seq.voxels.nbytes
    assert size > 3 * limit
    del seq
    spec = tmp_path / "spec.json"
    workers = tmp_path / "workers"
    workers.mkdir()
    spec.write_text(json.dumps({"root": str(cache.root), "name": "big", "source": str(source),
                                "settings": settings, "scale": 8 / side, "workers_dir": str(workers)}))  # fmt: skip
    proc = subprocess.run([sys.executable, str(PROBE), str(spec)], capture_output=True, text=True, timeout=600,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["clips"] == frames // 4
    assert report["self_growth"] < limit, report  # without the page release: about the dataset's size
    assert len(report["worker_growth"]) == 2 and max(report["worker_growth"]) < limit, report

"""Training shards: one directory per sequence with events, depth frames and metadata.

Layout of ``<root>/<split>/<seq>/``:
- ``events.npz``: ``x`` uint16, ``y`` uint16, ``t`` int64 ns (absolute event time), ``p`` int8 +/-1,
  time-sorted.
- ``depth.npz``: ``depth`` float32 (F, H, W) metres along optical Z (NaN = sky; finite surfaces
  beyond 80 m read 80), ``stamps_ns`` int64 (F,).  The training window of frame k is
  events with ``stamps_ns[k-1] < t <= stamps_ns[k]``.
- ``meta.json``: intrinsics, event-model parameters, seed, lighting, speed, ...

The npz archives are written with fixed zip timestamps so equal data give equal bytes.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from e2depth_ros.errors import ConfigError
from e2depth_ros.types import EventBatch

__all__ = ["SPLITS", "Sequence", "iter_sequences", "load_sequence", "write_npz", "write_sequence"]

SPLITS = ("train", "val", "test")
EVENTS_FILE = "events.npz"
DEPTH_FILE = "depth.npz"
META_FILE = "meta.json"
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


@dataclass(frozen=True, slots=True)
class Sequence:
    """One loaded shard: events, depth (F, H, W) float32 m, stamps (F,) int64 ns, metadata."""

    events: EventBatch
    depth_m: np.ndarray
    stamps_ns: np.ndarray
    meta: dict
    path: Path

    def window(self, k: int) -> EventBatch:
        """Events of depth frame ``k`` (k >= 1): ``stamps_ns[k-1] < t <= stamps_ns[k]``."""
        if not 1 <= k < len(self.stamps_ns):
            msg = f"frame index must be within [1, {len(self.stamps_ns) - 1}], got {k}"
            raise IndexError(msg)
        lo, hi = np.searchsorted(self.events.t, self.stamps_ns[[k - 1, k]], side="right")
        return self.events.slice(int(lo), int(hi))


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Deflate-compressed (level 1: 3x faster than 6, about the same size here) .npz with fixed entry
    timestamps, so equal data give identical bytes."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, arr in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue(), compresslevel=1)


def write_sequence(directory: Path, events: EventBatch, depth_m: np.ndarray, stamps_ns: np.ndarray, meta: dict) -> Path:
    """Write one shard directory (created if missing); returns it."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    write_npz(directory / EVENTS_FILE, {"x": events.x, "y": events.y, "t": events.t, "p": events.p})
    write_npz(directory / DEPTH_FILE, {"depth": depth_m.astype(np.float32), "stamps_ns": stamps_ns.astype(np.int64)})
    (directory / META_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return directory


def _load_npz(path: Path, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in keys if k not in z.files]
            if missing:
                msg = f"{path}: missing arrays {missing}"
                raise ConfigError(msg)
            return {k: z[k] for k in keys}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        msg = f"{path}: not a readable shard archive ({exc})"
        raise ConfigError(msg) from exc


def load_sequence(path: str | Path) -> Sequence:
    """Load a shard directory; raises ConfigError naming the file when something is missing or malformed."""
    path = Path(path)
    meta_path = path / META_FILE
    if not meta_path.is_file():
        msg = f"{meta_path}: no such shard metadata"
        raise ConfigError(msg)
    meta = json.loads(meta_path.read_text())
    ev = _load_npz(path / EVENTS_FILE, ("x", "y", "t", "p"))
    dp = _load_npz(path / DEPTH_FILE, ("depth", "stamps_ns"))
    depth, stamps = dp["depth"], dp["stamps_ns"]
    if depth.ndim != 3 or depth.shape[0] != stamps.shape[0] or depth.shape[1:] != (meta["height"], meta["width"]):
        msg = f"{path / DEPTH_FILE}: depth {depth.shape} does not match stamps {stamps.shape} and meta size"
        raise ConfigError(msg)
    events = EventBatch(
        ev["x"].astype(np.uint16, copy=False),
        ev["y"].astype(np.uint16, copy=False),
        ev["t"].astype(np.int64, copy=False),
        ev["p"].astype(np.int8, copy=False),
        int(meta["width"]),
        int(meta["height"]),
        meta.get("frame_id", ""),
    )
    return Sequence(events, depth, stamps, meta, path)


def iter_sequences(root: str | Path, split: str) -> Iterator[Sequence]:
    """Shards of one split of a dataset root (``<root>/<split>/seq_*``), in name order."""
    if split not in SPLITS:
        msg = f"split must be one of {SPLITS}, got {split!r}"
        raise ConfigError(msg)
    base = Path(root) / split
    if not base.is_dir():
        return
    for d in sorted(p for p in base.iterdir() if (p / META_FILE).is_file()):
        yield load_sequence(d)

"""On-disk, memory-mapped cache of training sequences (voxel grids, depth targets, stamps).

Why: keeping every grid in memory costs 1.8 MB per frame at 346x260, so MVSEC
``outdoor_day2`` alone would need over 20 GB.  Each recording is voxelised once into
``.npy`` files that every process (ranks, DataLoader workers) maps read-only; pages
are read on demand and dropped again after use (:meth:`MappedStorage.release`), so a
run's resident memory does not grow with the dataset.

An entry is keyed by the sha256 of its source files' bytes and of every setting that
changes the arrays (:func:`~e2depth_ros.train.data.voxel_settings`: bins, window rule,
canonical camera, normalisation) plus :data:`CACHE_VERSION`.  It is written into a
temporary directory and renamed into place with its ``manifest.json`` (shapes, byte
sizes, sha256 of every file), so a killed build never leaves an entry that looks
complete.  Opening checks the manifest, the sizes and the ``.npy`` headers (``verify
= "size"``, cheap) or also every byte (``"full"``); a stale or corrupted entry is
logged and rebuilt, never used.

Source hashes are memoised in ``sources.json`` by (path, size, mtime), so a 10 GB
bag is hashed once, not at every start.
"""

from __future__ import annotations

import hashlib
import json
import logging
import mmap
import os
import re
import secrets
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from e2depth_ros.errors import ConfigError
from e2depth_ros.train.data import Allocator, FrameSequence

__all__ = ["CACHE_VERSION", "VERIFY_MODES", "MappedStorage", "VoxelCache", "default_cache_root", "file_sha256"]

log = logging.getLogger(__name__)

#: bump when the arrays a build writes change for the same sources and settings
CACHE_VERSION = 1
VERIFY_MODES = ("size", "full")
_ARRAYS = {"voxels": "voxels.npy", "depth_m": "depth.npy", "stamps_ns": "stamps.npy"}
_MANIFEST = "manifest.json"
_PAGE = mmap.PAGESIZE


def file_sha256(path: Path, chunk: int = 1 << 22) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def default_cache_root(data_path: Path) -> Path:
    """Next to the data: ``<root>/.e2depth_cache`` for a simulator root, ``<parent>/.e2depth_cache`` for a bag."""
    from e2depth_ros.train.cli import is_bag

    return (data_path.parent if is_bag(data_path) else data_path) / ".e2depth_cache"


class _MappedNpy:
    """One read-only ``.npy`` mapping; :attr:`array` is a view of it."""

    def __init__(self, path: Path) -> None:
        with path.open("rb") as fh:
            version = np.lib.format.read_magic(fh)
            fmt = np.lib.format
            read_header = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
            shape, fortran, dtype = read_header(fh)
            offset = fh.tell()
            if fortran:
                msg = f"{path}: Fortran-ordered array"
                raise ValueError(msg)
            expected = offset + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
            size = os.fstat(fh.fileno()).st_size
            if size != expected:
                msg = f"{path}: {size} bytes, its header says {expected}"
                raise ValueError(msg)
            self._mmap = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) if size else None
        self.offset = offset
        if self._mmap is None:
            self.array = np.empty(shape, dtype)
        else:
            self.array = np.ndarray(shape, dtype, buffer=self._mmap, offset=offset)

    def release(self, first: int = 0, count: int | None = None) -> None:
        """``MADV_DONTNEED`` over rows ``[first, first + count)``: the pages leave this process's RSS
        (they stay in the page cache, and a later read maps them again)."""
        if self._mmap is None or not self.array.size:
            return
        row = self.array.strides[0] if self.array.ndim else self.array.nbytes
        n = self.array.shape[0] if count is None else count
        start = self.offset + first * row
        stop = min(len(self._mmap), start + n * row)
        start -= start % _PAGE
        if stop > start:
            self._mmap.madvise(mmap.MADV_DONTNEED, start, stop - start)


class MappedStorage:
    """The files of one cache entry, mapped lazily per process (picklable by path)."""

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self._maps: dict[str, _MappedNpy] = {}

    def open(self) -> dict[str, np.ndarray]:
        self._maps = {name: _MappedNpy(self.directory / file) for name, file in _ARRAYS.items()}
        return {name: m.array for name, m in self._maps.items()}

    def release(self, frames: slice | None = None) -> None:
        first = 0 if frames is None or frames.start is None else frames.start
        count = None if frames is None or frames.stop is None else frames.stop - first
        for name in ("voxels", "depth_m"):
            if name in self._maps:
                self._maps[name].release(first, count)

    def __getstate__(self) -> dict:
        return {"directory": self.directory, "_maps": {}}


class VoxelCache:
    """A cache directory of sequence entries (see the module docstring).

    ``get`` is the :class:`~e2depth_ros.train.data.SequenceSource` protocol: the loaders
    hand it the source files, the settings and a ``build(allocate)`` callback.
    """

    def __init__(self, root: str | Path, *, verify: str = "size") -> None:
        if verify not in VERIFY_MODES:
            msg = f"cache verification must be one of {VERIFY_MODES}, got {verify!r}"
            raise ConfigError(msg)
        self.root = Path(root)
        self.verify = verify
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            msg = f"cannot create the voxel cache {str(self.root)!r}: {err}"
            raise ConfigError(msg) from err
        #: what the last ``get`` calls did: "hit", "built" or "rebuilt (<reason>)", by source name
        self.events: list[tuple[str, str]] = []

    # -- keys ------------------------------------------------------------------------------
    def source_sha256(self, files: list[Path]) -> str:
        """Hash of the sources' names and bytes, memoised by (path, size, mtime) in ``sources.json``."""
        memo_path = self.root / "sources.json"
        try:
            memo = json.loads(memo_path.read_text())
        except (OSError, ValueError):
            memo = {}
        digest = hashlib.sha256()
        changed = False
        for f in files:
            st = f.stat()
            stamp = [st.st_size, st.st_mtime_ns]
            entry = memo.get(str(f.resolve()))
            if entry is None or entry.get("stat") != stamp:
                entry = {"stat": stamp, "sha256": file_sha256(f)}
                memo[str(f.resolve())] = entry
                changed = True
            digest.update(f"{f.name}:{entry['sha256']};".encode())
        if changed:
            _write_atomic(memo_path, json.dumps(memo, indent=1, sort_keys=True))
        return digest.hexdigest()

    @staticmethod
    def key(source_sha: str, settings: dict) -> str:
        doc = {"version": CACHE_VERSION, "source_sha256": source_sha, "settings": settings}
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()

    def entry_dir(self, name: str, key: str) -> Path:
        slug = re.sub(r"[^A-Za-z0-9._-]+", "_", Path(name).name or "seq")[:60]
        parent = re.sub(r"[^A-Za-z0-9._-]+", "_", Path(name).parent.name)[:30]
        return self.root / f"{parent}--{slug}-{key[:20]}"

    # -- get / build -----------------------------------------------------------------------
    def get(
        self, name: str, files: list[Path], settings: dict, build: Callable[[Allocator], FrameSequence]
    ) -> FrameSequence:
        """The cached sequence for these sources and settings, built (or rebuilt) when needed."""
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            msg = f"training data {name!r}: missing files {missing}"
            raise ConfigError(msg)
        key = self.key(self.source_sha256(files), settings)
        directory = self.entry_dir(name, key)
        reason = "missing"
        if directory.exists():
            try:
                seq = self._open(directory, key)
            except (OSError, ValueError, KeyError) as err:
                reason = f"corrupted: {err}"
                log.warning("voxel cache entry %s is unusable (%s): rebuilding it", directory, err)
            else:
                self.events.append((name, "hit"))
                return seq
        self._build(directory, key, name, settings, build)
        self.events.append((name, "built" if reason == "missing" else f"rebuilt ({reason})"))
        return self._open(directory, key)

    def _build(
        self, directory: Path, key: str, name: str, settings: dict, build: Callable[[Allocator], FrameSequence]
    ) -> None:
        tmp = self.root / f".tmp-{directory.name}-{secrets.token_hex(4)}"
        tmp.mkdir(parents=True)
        try:
            mapped: dict[str, np.memmap] = {}

            def allocate(array: str, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
                out = np.lib.format.open_memmap(tmp / f"{array}.npy", mode="w+", dtype=dtype, shape=shape)
                mapped[array] = out
                return out

            seq = build(allocate)
            for array in mapped.values():
                array.flush()
            voxels = seq.voxels
            if not isinstance(voxels, np.memmap):
                np.save(tmp / _ARRAYS["voxels"], np.ascontiguousarray(voxels, np.float32))
            del voxels
            mapped.clear()
            np.save(tmp / _ARRAYS["depth_m"], np.ascontiguousarray(seq.depth_m, np.float32))
            np.save(tmp / _ARRAYS["stamps_ns"], np.ascontiguousarray(seq.stamps_ns, np.int64))
            files = {}
            for array, file in _ARRAYS.items():
                path = tmp / file
                files[array] = {"file": file, "bytes": path.stat().st_size, "sha256": file_sha256(path)}
            manifest = {
                "version": CACHE_VERSION,
                "key": key,
                "name": seq.name,
                "source": name,
                "settings": settings,
                "frames": len(seq),
                "shapes": {"voxels": list(seq.voxels.shape), "depth_m": list(seq.depth_m.shape)},
                "files": files,
                "meta": seq.meta,
            }
            (tmp / _MANIFEST).write_text(json.dumps(manifest, indent=1, default=str))
            del seq
            if directory.exists():
                shutil.rmtree(directory)
            try:
                os.replace(tmp, directory)
            except OSError:
                if not (directory / _MANIFEST).is_file():
                    raise
                shutil.rmtree(tmp)  # another process finished the same entry first: theirs is used
                return
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        gib = sum(f["bytes"] for f in files.values()) / 2**30
        log.info("voxel cache: built %s (%d frames, %.3f GiB) for %s", directory.name, manifest["frames"], gib, name)

    def _open(self, directory: Path, key: str) -> FrameSequence:
        manifest = json.loads((directory / _MANIFEST).read_text())
        if manifest.get("version") != CACHE_VERSION or manifest.get("key") != key:
            msg = f"manifest key/version {manifest.get('key', '')[:12]}/{manifest.get('version')} do not match"
            raise ValueError(msg)
        for info in manifest["files"].values():
            path = directory / info["file"]
            size = path.stat().st_size
            if size != info["bytes"]:
                msg = f"{info['file']} has {size} bytes, the manifest says {info['bytes']} (truncated?)"
                raise ValueError(msg)
            if self.verify == "full" and file_sha256(path) != info["sha256"]:
                msg = f"{info['file']} does not match its sha256"
                raise ValueError(msg)
        storage = MappedStorage(directory)
        arrays = storage.open()
        for array, shape in manifest["shapes"].items():
            if list(arrays[array].shape) != shape:
                msg = f"{array} has shape {arrays[array].shape}, the manifest says {shape}"
                raise ValueError(msg)
        if arrays["stamps_ns"].shape != (manifest["frames"],):
            msg = f"stamps have shape {arrays['stamps_ns'].shape}, expected ({manifest['frames']},)"
            raise ValueError(msg)
        return FrameSequence(
            manifest["name"], arrays["voxels"], arrays["depth_m"], arrays["stamps_ns"], manifest["meta"], storage
        )


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)

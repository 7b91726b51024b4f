"""Which bags an evaluation scores, and what each one is (lighting, layout, speed).

A simulated dataset lists its sequences in ``dataset.json`` with their split, and
each sequence directory holds ``meta.json`` next to its ``bag/`` (``--format both``
or ``mcap``) or its shard files (``events.npz``, ``depth.npz``): the bag is replayed
where there is one, else the shard (:mod:`~e2depth_ros.evaluation.shard_source`),
and scores are grouped by the metadata's fields.  Any other rosbag2 directory,
``.mcap``/``.db3`` file or ROS 1 bag is scored as given, with unknown metadata (or
the ``meta.json`` beside it, if any).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from e2depth_ros.errors import ConfigError
from e2depth_ros.evaluation.shard_source import is_shard

__all__ = ["SPLITS", "UNKNOWN", "EvalSequence", "find_sequences"]

#: ``--split`` choices; ``all`` takes every sequence of a dataset
SPLITS = ("train", "val", "test", "all")
#: the group of a sequence whose metadata lacks the grouping field
UNKNOWN = "unknown"


@dataclass(frozen=True)
class EvalSequence:
    """One bag to score, with the simulator's description of it where there is one."""

    name: str
    bag: Path
    dataset: str = ""
    lighting: str = UNKNOWN
    layout: str = UNKNOWN
    mean_speed_mps: float | None = None
    camera_height_m: float | None = None
    camera_pitch_deg: float | None = None


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        msg = f"cannot read {path}: {err}"
        raise ConfigError(msg) from err


def _described(name: str, bag: Path, dataset: str, meta: dict) -> EvalSequence:
    speed, height, pitch = (meta.get(k) for k in ("mean_speed_mps", "camera_height_m", "camera_pitch_bias_deg"))
    return EvalSequence(
        name=name,
        bag=bag,
        dataset=dataset,
        lighting=str(meta.get("lighting") or UNKNOWN),
        layout=str(meta.get("layout") or UNKNOWN),
        mean_speed_mps=float(speed) if isinstance(speed, int | float) else None,
        camera_height_m=float(height) if isinstance(height, int | float) else None,
        camera_pitch_deg=float(pitch) if isinstance(pitch, int | float) else None,
    )


def _dataset_sequences(root: Path, split: str) -> list[EvalSequence]:
    doc = _read_json(root / "dataset.json")
    entries = doc.get("sequences")
    if not isinstance(entries, list):
        msg = f"{root / 'dataset.json'} lists no sequences"
        raise ConfigError(msg)
    out = []
    for entry in entries:
        if split != "all" and entry.get("split") != split:
            continue
        seq_dir = root / str(entry.get("path", ""))
        bag = seq_dir / "bag"
        if not (bag / "metadata.yaml").is_file():
            if not is_shard(seq_dir):
                msg = f"sequence {seq_dir} has neither a bag nor a complete shard (events.npz, depth.npz, meta.json)"
                raise ConfigError(msg)
            bag = seq_dir
        meta_path = seq_dir / "meta.json"
        meta = _read_json(meta_path) if meta_path.is_file() else entry
        out.append(_described(f"{root.name}/{entry.get('name', seq_dir.name)}", bag, root.name, meta))
    return out


def _single_bag(path: Path) -> EvalSequence:
    """A bag given directly; a simulator sequence (``SEQ/bag``) keeps its ``meta.json``."""
    bag_dir = path if path.is_dir() else path.parent
    for meta_path in (bag_dir / "meta.json", bag_dir.parent / "meta.json"):
        if meta_path.is_file():
            seq_dir = meta_path.parent
            dataset = seq_dir.parent.parent.name if seq_dir.parent.name in SPLITS else ""
            name = f"{dataset}/{seq_dir.name}" if dataset else seq_dir.name
            return _described(name, path, dataset, _read_json(meta_path))
    return EvalSequence(name=path.stem if path.is_file() else path.name, bag=path)


def find_sequences(paths: Iterable[str | Path], split: str = "test") -> list[EvalSequence]:
    """The sequences to score: ``split`` of every dataset directory, and every bag or shard given directly.

    Raises ConfigError for a missing path, an unknown split, a sequence with neither bag nor shard,
    a bag given twice, or nothing to score.
    """
    if split not in SPLITS:
        msg = f"split must be one of {SPLITS}, got {split!r}"
        raise ConfigError(msg)
    found: list[EvalSequence] = []
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            msg = f"no such dataset or bag: {path}"
            raise ConfigError(msg)
        if (path / "dataset.json").is_file():
            selected = _dataset_sequences(path, split)
            if not selected:
                msg = f"dataset {path} has no {split} sequences (try --split all, or give the bag itself)"
                raise ConfigError(msg)
            found += selected
        else:
            found.append(_single_bag(path))
    bags = [s.bag.resolve() for s in found]
    twice = sorted({str(b) for b in bags if bags.count(b) > 1})
    if twice:
        msg = f"bags given more than once: {', '.join(twice)}"
        raise ConfigError(msg)
    if not found:
        msg = "nothing to evaluate: give dataset directories or bags"
        raise ConfigError(msg)
    return found

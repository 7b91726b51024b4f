"""The model shipped in ``models/``: found in the installed share directory, then in the source tree."""

from __future__ import annotations

import contextlib
from pathlib import Path

from e2depth_ros.errors import CheckpointError

__all__ = ["CHECKPOINT_SUFFIXES", "require_checkpoint", "shipped_checkpoint"]

CHECKPOINT_SUFFIXES = (".pth.tar", ".pth", ".pt")


def shipped_checkpoint() -> Path | None:
    """The first checkpoint in ``share/e2depth_ros/models`` (ament index), else ``<repo>/models``; None if neither."""
    dirs = []
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:  # a plain Python install without ament_index_python: the source tree only
        pass
    else:
        with contextlib.suppress(PackageNotFoundError, ValueError, KeyError):
            dirs.append(Path(get_package_share_directory("e2depth_ros")) / "models")
    dirs.append(Path(__file__).resolve().parents[2] / "models")
    for d in dirs:
        if not d.is_dir():
            continue
        found = sorted(p for p in d.glob("*") if p.is_file() and p.name.endswith(CHECKPOINT_SUFFIXES))
        if found:
            return found[0]
    return None


def require_checkpoint(path: Path | None) -> Path:
    """``path`` if given, else the shipped model; CheckpointError when there is neither (CLIs)."""
    if path is not None:
        return Path(path)
    found = shipped_checkpoint()
    if found is None:
        msg = "no --checkpoint given and no shipped model in models/"
        raise CheckpointError(msg)
    return found

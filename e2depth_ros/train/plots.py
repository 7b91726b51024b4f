"""Pictures of a training run: ``curves.png`` and ``preview.png`` (matplotlib, Agg backend).

Kept small and local to training: there is no shared rendering module in the package
yet (``e2depth_ros/visualization`` is planned for replay pictures, issue 15); the two
functions here take plain arrays so they can move there unchanged.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["plot_curves", "plot_preview", "plotting_available"]

log = logging.getLogger(__name__)


def plotting_available() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    from matplotlib import pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    """Write through a temporary file so a watcher never reads half a PNG."""
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=100)
    os.replace(tmp, path)


def plot_curves(path: Path, train: Sequence[dict], val: Sequence[dict]) -> None:
    """Train loss against step, validation abs_rel and delta1 against step (metric flavour)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4), constrained_layout=True)
    steps = [r["step"] for r in train]
    axes[0].plot(steps, [r["loss"] for r in train], lw=1)
    axes[0].set(title="train loss", xlabel="step")
    if train and min(r["loss"] for r in train) > 0:
        axes[0].set_yscale("log")
    for ax, key, title in ((axes[1], "abs_rel", "validation abs_rel"), (axes[2], "delta1", "validation δ1")):
        ax.plot([r["step"] for r in val], [r[key] for r in val], "o-", ms=3)
        ax.set(title=title, xlabel="step")
    for ax in axes:
        ax.grid(alpha=0.3)
    _save(fig, path)
    plt.close(fig)


def plot_preview(path: Path, frames: Sequence[dict], *, title: str = "") -> None:
    """One row per frame: events (voxel sum over bins) | prediction | ground truth (metres, log colour scale).

    ``frames``: dicts with ``voxels`` (B, H, W), ``pred_m`` and ``gt_m`` (H, W; NaN = invalid).
    """
    from matplotlib.colors import LogNorm

    plt = _pyplot()
    n = max(len(frames), 1)
    fig, axes = plt.subplots(n, 3, figsize=(9, 2.4 * n), squeeze=False, constrained_layout=True)
    depth_cmap = plt.get_cmap("magma_r").with_extremes(bad="0.6")
    for row, frame in zip(axes, frames, strict=False):
        events = np.asarray(frame["voxels"]).sum(axis=0)
        lim = float(np.abs(events).max()) or 1.0
        gt, pred = np.asarray(frame["gt_m"]), np.asarray(frame["pred_m"])
        finite = gt[np.isfinite(gt) & (gt > 0)]
        lo, hi = np.percentile(finite, [2, 98]) if finite.size else (1.0, 80.0)
        norm = LogNorm(vmin=max(float(lo), 0.1), vmax=max(float(hi), float(lo) * 1.01, 0.2))
        row[0].imshow(events, cmap="RdBu_r", vmin=-lim, vmax=lim)
        row[1].imshow(np.where(pred > 0, pred, np.nan), cmap=depth_cmap, norm=norm)
        image = row[2].imshow(np.where(gt > 0, gt, np.nan), cmap=depth_cmap, norm=norm)
        fig.colorbar(image, ax=row[2], fraction=0.046, label="m")
        row[0].set_ylabel(frame.get("label", ""), fontsize=8)
    for ax, name in zip(axes[0], ("events", "prediction", "ground truth"), strict=True):
        ax.set_title(name)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=9)
    _save(fig, path)
    plt.close(fig)

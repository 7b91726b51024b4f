"""Pictures of a training run: ``curves.png`` (matplotlib, Agg backend) and ``preview.png``.

The preview reuses the strips of :mod:`e2depth_ros.visualization` (the pictures of replay
and predict), so a validation frame looks the same in training and in replay.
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


def plot_preview(path: Path, frames: Sequence[dict], *, depth_range: tuple[float, float], title: str = "") -> None:
    """Strips of the shared renderer (:mod:`e2depth_ros.visualization`: events | prediction | ground truth
    | error, one log colour bar in metres), one row per frame, stacked into one PNG.

    ``frames``: dicts with ``voxels`` (B, H, W), ``pred_m`` and ``gt_m`` (H, W; NaN = invalid)
    and a ``label``; ``depth_range`` is the encoding's (min, max) depth in metres.
    """
    from e2depth_ros.evaluation.metrics import MetricAccumulator
    from e2depth_ros.visualization import DepthColours, StripRenderer, voxel_events_image
    from e2depth_ros.visualization.writers import save_png

    height, width = np.asarray(frames[0]["gt_m"]).shape
    renderer = StripRenderer(DepthColours(*depth_range), width, height)
    rows = []
    for frame in frames:
        acc = MetricAccumulator("metric", max_depth=depth_range[1])
        acc.add(frame["pred_m"], frame["gt_m"])
        m = acc.result()["all"]
        metrics = {k: m[k] for k in ("abs_rel", "rmse", "delta1")}
        label = f"{title} {frame.get('label', '')}".strip()
        rows.append(
            renderer.render(voxel_events_image(frame["voxels"]), frame["pred_m"], frame["gt_m"], metrics, label)
        )
    tmp = path.with_name(f".{path.name}.tmp.png")
    save_png(tmp, np.concatenate(rows, axis=0))
    os.replace(tmp, path)

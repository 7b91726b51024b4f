"""Scores of many sequences side by side: per group means, a constant baseline, the paper's level.

Means are over sequences (each sequence's own frame mean, metric flavour), so a long
sequence does not outweigh the others: the rule of the model cards' tables.  The
constant baseline predicts one depth for every pixel of every frame; beating it on
every metric is the least a depth network must do.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np

from e2depth_ros.errors import ConfigError
from e2depth_ros.evaluation.metrics import CUTOFFS_M, MetricAccumulator

__all__ = [
    "DEFAULT_CONSTANT_M",
    "PAPER_TOWN10",
    "SUMMARY_KEYS",
    "ConstantBaseline",
    "format_groups",
    "group_means",
    "headline",
    "markdown_groups",
]

#: the constant of the shipped model card's baseline: the median valid depth of the
#: ``davis346`` + ``half`` train splits (``params/sim_dataset.yaml``), in metres
DEFAULT_CONSTANT_M = 8.01

#: the summarised values: metric-flavour abs_rel, RMSE and delta1 over all valid pixels, and the
#: mean absolute error (m) below each GT cutoff
SUMMARY_KEYS = ("abs_rel", "rmse", "delta1", *(f"mae_{c:g}m" for c in CUTOFFS_M))

#: E2Depth on DENSE Town10 as the paper reports it (what issue 11 compares against); RMSE not given
PAPER_TOWN10 = {"abs_rel": 0.220, "rmse": math.nan, "delta1": 0.724, "mae_10m": 0.61, "mae_20m": 1.45, "mae_30m": 2.42}


def headline(metrics: Mapping[str, Mapping[str, Mapping[str, float]]]) -> dict[str, float]:
    """The :data:`SUMMARY_KEYS` of one sequence's replay metrics (``{"metric": {"all": ..., "10m": ...}}``)."""
    groups = metrics["metric"]
    out = {k: float(groups["all"][k]) for k in ("abs_rel", "rmse", "delta1")}
    for c in CUTOFFS_M:
        out[f"mae_{c:g}m"] = float(groups.get(f"{c:g}m", {}).get("mean_abs_error", math.nan))
    return out


class ConstantBaseline:
    """Scores ``depth_m`` everywhere against the same ground truth the model is scored on."""

    def __init__(self, depth_m: float = DEFAULT_CONSTANT_M, max_depth: float = 80.0) -> None:
        self.depth_m = self.check(depth_m)
        self._acc = MetricAccumulator("metric", max_depth=max_depth, cutoffs=CUTOFFS_M)

    @staticmethod
    def check(depth_m: float) -> float:
        """``depth_m`` as a float; ConfigError unless it is a finite positive depth (a CLI checks it up front)."""
        if not (math.isfinite(depth_m) and depth_m > 0):
            msg = f"the constant baseline needs a finite positive depth in metres, got {depth_m}"
            raise ConfigError(msg)
        return float(depth_m)

    def add(self, gt_m: np.ndarray) -> None:
        self._acc.add(np.full(np.shape(gt_m), self.depth_m, np.float32), gt_m)

    def result(self) -> dict[str, float]:
        """Its :data:`SUMMARY_KEYS` (NaN before any frame)."""
        if self._acc.frames == 0:
            return dict.fromkeys(SUMMARY_KEYS, math.nan)
        return headline({"metric": self._acc.result()})


def group_means(rows: Iterable[tuple[str, Mapping[str, float]]]) -> dict[str, dict[str, float]]:
    """``(group, values)`` per sequence -> per group (and ``all``) the mean of each key and ``sequences``.

    A NaN (e.g. no pixel below a cutoff in one sequence) is left out of that key's mean.
    """
    by_group: dict[str, list[Mapping[str, float]]] = {}
    for group, values in rows:
        by_group.setdefault(group, []).append(values)
        if group != "all":
            by_group.setdefault("all", []).append(values)
    out = {}
    for group in sorted(by_group, key=lambda g: (g == "all", g)):
        members = by_group[group]
        means: dict[str, float] = {"sequences": float(len(members))}
        for key in SUMMARY_KEYS:
            vals = np.asarray([m.get(key, math.nan) for m in members], np.float64)
            vals = vals[np.isfinite(vals)]
            means[key] = float(vals.mean()) if vals.size else math.nan
        out[group] = means
    return out


def format_groups(columns: Mapping[str, Mapping[str, Mapping[str, float]]], paper: bool = True) -> str:
    """Text table: one row per group, one block of :data:`SUMMARY_KEYS` per column (e.g. model, constant).

    ``paper`` appends the :data:`PAPER_TOWN10` row (its ``rmse`` is not reported: nan).
    """
    width = 9
    block = " ".join(f"{k:>{width}}" for k in SUMMARY_KEYS)
    names = list(columns)
    title = f"{'':<15} " + " | ".join(f"{n:<{len(block)}}" for n in names)
    head = f"{'group':<10} {'seqs':>4} " + " | ".join(block for _ in names)
    lines = [title.rstrip(), head, "-" * len(head)]

    def cells(values: Mapping[str, float]) -> str:
        return " ".join(f"{values.get(k, math.nan):>{width}.3f}" for k in SUMMARY_KEYS)

    for group in columns[names[0]] if names else ():
        seqs = int(columns[names[0]][group].get("sequences", 0))
        lines.append(f"{group:<10} {seqs:>4} " + " | ".join(cells(columns[n][group]) for n in names))
    if paper:
        lines.append(f"{'paper Town10':<15} " + cells(PAPER_TOWN10))
    return "\n".join(lines)


def _md_cells(values: Mapping[str, float]) -> list[str]:
    cutoffs = " / ".join(f"{values.get(f'mae_{c:g}m', math.nan):.2f}" for c in CUTOFFS_M)
    return [f"{values.get('abs_rel', math.nan):.3f}", f"{values.get('rmse', math.nan):.2f}",
            f"{values.get('delta1', math.nan):.3f}", cutoffs]  # fmt: skip


def markdown_groups(columns: Mapping[str, Mapping[str, Mapping[str, float]]]) -> str:
    """The :func:`format_groups` table in Markdown (for model cards): abs_rel, RMSE, δ1, 10/20/30 m errors."""
    names = list(columns)
    cutoffs = "/".join(f"{c:g}" for c in CUTOFFS_M)
    head = ["group", "sequences"]
    for n in names:
        head += [f"{n}: abs_rel", "RMSE (m)", "δ1", f"mean abs err {cutoffs} m"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for group in columns[names[0]] if names else ():
        row = [group, str(int(columns[names[0]][group].get("sequences", 0)))]
        for n in names:
            row += _md_cells(columns[n][group])
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)

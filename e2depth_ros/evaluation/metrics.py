"""The paper's depth metrics, in two flavours.

``official`` reproduces ``evaluation.py`` of uzh-rpg/rpg_e2depth (17d453c) including
its quirks, so numbers are comparable with the paper:

* the GT is clipped to ``max_depth`` and rescaled per frame so that its maximum equals
  ``max_depth`` (``T = clip(T, 0, D) / nanmax(T) * D``), which is not metric when a frame
  has no pixel at the clip distance;
* valid pixels are ``0 < T < max(T)`` and ``0 < P < max(T)`` (the sky, at the clip
  distance, is excluded, and so is any prediction at or beyond it);
* ``sq_rel`` divides by ``T**2`` (not ``T``); ``silog`` is ``var(log T - log P)``
  without square root; ``eps = 1e-5`` is added to every denominator and logarithm;
  delta thresholds use ``<=``;
* the cutoff variants (10/20/30 m) add ``nan_to_num(T) < c`` to the mask;
* every value is computed per frame and averaged over frames; a frame whose mask is
  empty yields NaN and poisons the mean exactly as in the official script.

``metric`` is the NaN-safe, standard (Eigen/KITTI) variant: no GT rescale, valid pixels
are finite ``0 < T <= max_depth`` with a finite positive prediction, ``sq_rel`` divides by
``T``, ``silog = sqrt(var(log T - log P))``, thresholds use ``<``, no eps.  Frames with an
empty mask are skipped and counted (``frames_empty``) instead of poisoning the mean.

Both take metric depth in metres (H, W), NaN = invalid.  Predictions from the network
are ``max_depth * exp(alpha * (d - 1))``, identical to the official conversion when the
encoding's ``max_depth`` equals the evaluation's ``clip_distance``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from e2depth_ros.errors import ConfigError

__all__ = [
    "CUTOFFS_M",
    "FLAVOURS",
    "METRIC_KEYS",
    "MetricAccumulator",
    "format_table",
    "frame_metrics",
]

FLAVOURS = ("official", "metric")
CUTOFFS_M = (10.0, 20.0, 30.0)
OFFICIAL_EPS = 1e-5

#: per-mask metric names, in the order of the printed table
METRIC_KEYS = (
    "abs_rel",
    "sq_rel",
    "rmse",
    "rmse_log",
    "silog",
    "mean_abs_error",
    "median_diff",
    "delta1",
    "delta2",
    "delta3",
    "mean_target",
    "median_target",
    "mean_pred",
    "median_pred",
    "valid_px",
)


def _check_flavour(flavour: str) -> None:
    if flavour not in FLAVOURS:
        msg = f"unknown metric flavour {flavour!r}; expected one of {FLAVOURS}"
        raise ConfigError(msg)


def _per_mask(t: np.ndarray, p: np.ndarray, official: bool) -> dict[str, float]:
    """Metrics over already-masked 1-D float64 target/prediction arrays (metres)."""
    eps = OFFICIAL_EPS if official else 0.0
    n = t.size
    if n == 0:
        return {k: (0.0 if k == "valid_px" else math.nan) for k in METRIC_KEYS}
    ratio = np.maximum(t / (p + eps), p / (t + eps))
    g = np.log(t + eps) - np.log(p + eps)
    diff = np.abs(t - p)
    var_g = float(np.mean(g**2) - np.mean(g) ** 2)
    sq_rel = diff**2 / (t**2 + eps) if official else diff**2 / t
    below = np.less_equal if official else np.less
    med_t, med_p = float(np.median(t)), float(np.median(p))
    return {
        "abs_rel": float(np.mean(diff / (t + eps))),
        "sq_rel": float(np.mean(sq_rel)),
        "rmse": float(np.sqrt(np.mean(diff**2))),
        "rmse_log": float(np.sqrt(np.mean(g**2))),
        "silog": var_g if official else math.sqrt(max(var_g, 0.0)),
        "mean_abs_error": float(np.mean(diff)),
        "median_diff": abs(med_t - med_p),
        "delta1": float(np.mean(below(ratio, 1.25))),
        "delta2": float(np.mean(below(ratio, 1.25**2))),
        "delta3": float(np.mean(below(ratio, 1.25**3))),
        "mean_target": float(np.mean(t)),
        "median_target": med_t,
        "mean_pred": float(np.mean(p)),
        "median_pred": med_p,
        "valid_px": float(n),
    }


def _official_masks(gt: np.ndarray, pred: np.ndarray, max_depth: float) -> tuple[np.ndarray, np.ndarray]:
    """Rescaled GT and the base valid mask of ``evaluation.py``."""
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.clip(gt, 0.0, max_depth)
        finite = t[~np.isnan(t)]
        if finite.size == 0 or finite.max() <= 0:
            return np.full_like(t, math.nan), np.zeros(t.shape, bool)
        t = t / finite.max() * max_depth
        t_max = np.nanmax(t)
        mask = (t > 0) & (t < t_max) & (pred > 0) & (pred < t_max)
    return t, mask


def _metric_masks(gt: np.ndarray, pred: np.ndarray, max_depth: float) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(invalid="ignore"):
        mask = np.isfinite(gt) & (gt > 0) & (gt <= max_depth) & np.isfinite(pred) & (pred > 0)
    return gt, mask


def frame_metrics(
    pred_m: np.ndarray,
    gt_m: np.ndarray,
    flavour: str = "metric",
    *,
    max_depth: float = 80.0,
    cutoffs: Sequence[float] = CUTOFFS_M,
) -> dict[str, dict[str, float]]:
    """Metrics of one frame: ``{"all": {...}, "10m": {...}, ...}`` (see :data:`METRIC_KEYS`).

    Args:
        pred_m: (H, W) predicted depth in metres.
        gt_m: (H, W) ground-truth depth in metres, NaN = invalid.
        flavour: ``"official"`` or ``"metric"`` (module docstring).
        max_depth: clip distance in metres (official ``--clip_distance``).
        cutoffs: GT cutoffs in metres for the ``"<c>m"`` groups.
    """
    _check_flavour(flavour)
    pred = np.asarray(pred_m, dtype=np.float64)
    gt = np.asarray(gt_m, dtype=np.float64)
    if pred.shape != gt.shape:
        msg = f"prediction shape {pred.shape} does not match ground-truth shape {gt.shape}"
        raise ConfigError(msg)
    official = flavour == "official"
    t, mask = (_official_masks if official else _metric_masks)(gt, pred, max_depth)
    out = {"all": _per_mask(t[mask], pred[mask], official)}
    for c in cutoffs:
        cmask = mask & (np.nan_to_num(t) < c)
        out[f"{c:g}m"] = _per_mask(t[cmask], pred[cmask], official)
    return out


@dataclass
class MetricAccumulator:
    """Per-frame metrics averaged over frames (the official aggregation).

    ``official``: plain sum / number of frames, NaN frames included (as ``evaluation.py``).
    ``metric``: frames whose mask is empty are skipped and counted in ``frames_empty``.
    """

    flavour: str = "metric"
    max_depth: float = 80.0
    cutoffs: tuple[float, ...] = CUTOFFS_M
    frames: int = 0
    _per_group: dict[str, dict[str, list[float]]] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        _check_flavour(self.flavour)

    def add(self, pred_m: np.ndarray, gt_m: np.ndarray) -> dict[str, dict[str, float]]:
        """Score one frame, remember it and return its metrics."""
        m = frame_metrics(pred_m, gt_m, self.flavour, max_depth=self.max_depth, cutoffs=self.cutoffs)
        self.record(m)
        return m

    def record(self, m: dict[str, dict[str, float]]) -> None:
        """Remember one frame's metrics already computed by an accumulator of the same settings.

        Lets a per-sequence accumulator share the frames of a pooled one without scoring them twice.
        """
        self.frames += 1
        for group, values in m.items():
            store = self._per_group.setdefault(group, {k: [] for k in METRIC_KEYS})
            for k, v in values.items():
                store[k].append(v)

    def result(self) -> dict[str, dict[str, float]]:
        """Mean over frames per group and metric, plus ``frames`` and ``frames_empty``."""
        out: dict[str, dict[str, float]] = {}
        for group, store in self._per_group.items():
            valid = np.asarray(store["valid_px"])
            empty = int(np.sum(valid == 0))
            res: dict[str, float] = {}
            for k, vals in store.items():
                arr = np.asarray(vals, dtype=np.float64)
                if k == "valid_px":
                    res[k] = float(arr.sum())
                elif self.flavour == "official":
                    res[k] = float(arr.sum() / self.frames)
                else:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", RuntimeWarning)
                        res[k] = float(np.nanmean(arr[valid > 0])) if np.any(valid > 0) else math.nan
            res["frames"] = float(self.frames)
            res["frames_empty"] = float(empty)
            out[group] = res
        return out


def format_table(results: dict[str, dict[str, dict[str, float]]], keys: Sequence[str] = METRIC_KEYS[:10]) -> str:
    """Text table: one row per (flavour, group), one column per metric."""
    header = f"{'flavour':<9} {'group':<5} " + " ".join(f"{k:>14}" for k in keys)
    rows = [header, "-" * len(header)]
    for flavour, groups in results.items():
        for group, values in groups.items():
            cells = " ".join(f"{values.get(k, math.nan):>14.4f}" for k in keys)
            rows.append(f"{flavour:<9} {group:<5} {cells}")
    return "\n".join(rows)

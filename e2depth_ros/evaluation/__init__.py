"""Scoring against ground truth, shared by replay and training validation.

``metrics``: the paper's metrics (official quirks and a NaN-safe metric flavour);
``bag``: reading MVSEC-layout ROS 2 bags (raw event messages + depth images);
``frame_windows``: one event window per depth frame (replay ``--sync frames`` and training);
``runtime``: scoped torch thread settings for the offline drivers.
"""

from e2depth_ros.evaluation.metrics import (
    CUTOFFS_M,
    FLAVOURS,
    METRIC_KEYS,
    MetricAccumulator,
    format_table,
    frame_metrics,
)

__all__ = ["CUTOFFS_M", "FLAVOURS", "METRIC_KEYS", "MetricAccumulator", "format_table", "frame_metrics"]

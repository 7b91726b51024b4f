"""Each metric formula against tiny examples computed by hand in this file."""

from __future__ import annotations

import math

import numpy as np
import pytest

from e2depth_ros.errors import ConfigError
from e2depth_ros.evaluation.metrics import MetricAccumulator, frame_metrics

NAN = float("nan")
# GT max is 40 m: the official flavour rescales it to 80 m, i.e. doubles every value.
GT = np.array([[10.0, 40.0], [NAN, 20.0]], np.float32)
PRED = np.array([[25.0, 50.0], [30.0, 32.0]], np.float32)


def test_official_formulas_reproduce_evaluation_py_quirks() -> None:
    m = frame_metrics(PRED, GT, "official")["all"]
    # rescaled GT = [[20, 80], [nan, 40]]; 80 is excluded (T < max T), NaN excluded.
    # remaining pairs (t, p): (20, 25) and (40, 32)
    eps = 1e-5
    assert m["valid_px"] == 2
    assert m["abs_rel"] == pytest.approx((5 / (20 + eps) + 8 / (40 + eps)) / 2, rel=1e-9)
    assert m["sq_rel"] == pytest.approx((25 / (400 + eps) + 64 / (1600 + eps)) / 2, rel=1e-9)  # divides by t^2
    assert m["rmse"] == pytest.approx(math.sqrt((25 + 64) / 2), rel=1e-9)
    g1, g2 = math.log(20 + eps) - math.log(25 + eps), math.log(40 + eps) - math.log(32 + eps)
    assert m["rmse_log"] == pytest.approx(math.sqrt((g1**2 + g2**2) / 2), rel=1e-9)
    assert m["silog"] == pytest.approx((g1**2 + g2**2) / 2 - ((g1 + g2) / 2) ** 2, rel=1e-9)  # no sqrt
    assert m["mean_abs_error"] == pytest.approx(6.5, rel=1e-9)
    assert m["median_diff"] == pytest.approx(abs(30.0 - 28.5), rel=1e-9)
    # both ratios are 1.25 minus an eps-sized amount: "<=" counts them
    assert m["delta1"] == 1.0
    assert m["mean_target"] == pytest.approx(30.0)
    assert m["median_pred"] == pytest.approx(28.5)


def test_official_cutoffs_and_empty_cutoff_is_nan() -> None:
    m = frame_metrics(PRED, GT, "official")
    assert m["30m"]["valid_px"] == 1  # only t = 20 (rescaled) is below 30 m
    assert m["30m"]["mean_abs_error"] == pytest.approx(5.0)
    assert m["20m"]["valid_px"] == 0  # strict "<"
    assert math.isnan(m["10m"]["mean_abs_error"])


def test_official_excludes_prediction_at_or_beyond_gt_max() -> None:
    gt = np.array([[80.0, 30.0, 50.0]])
    pred = np.array([[40.0, 80.0, 45.0]])
    m = frame_metrics(pred, gt, "official")["all"]
    assert m["valid_px"] == 1  # t=80 excluded, p=80 excluded
    assert m["mean_abs_error"] == pytest.approx(5.0)


def test_metric_flavour_standard_definitions_no_rescale() -> None:
    m = frame_metrics(PRED, GT, "metric")["all"]
    # pairs (t, p): (10, 25), (40, 50), (20, 32)
    assert m["valid_px"] == 3
    assert m["abs_rel"] == pytest.approx((1.5 + 0.25 + 0.6) / 3)
    assert m["sq_rel"] == pytest.approx((22.5 + 2.5 + 7.2) / 3)  # divides by t
    assert m["rmse"] == pytest.approx(math.sqrt((225 + 100 + 144) / 3))
    g = [math.log(10 / 25), math.log(40 / 50), math.log(20 / 32)]
    mean_g = sum(g) / 3
    assert m["silog"] == pytest.approx(math.sqrt(sum(x * x for x in g) / 3 - mean_g**2))
    assert m["rmse_log"] == pytest.approx(math.sqrt(sum(x * x for x in g) / 3))
    # ratios 2.5, 1.25, 1.6: strict "<" thresholds 1.25, 1.5625, 1.953125
    assert m["delta1"] == 0.0
    assert m["delta2"] == pytest.approx(1 / 3)
    assert m["delta3"] == pytest.approx(2 / 3)
    assert m["mean_abs_error"] == pytest.approx((15 + 10 + 12) / 3)
    assert frame_metrics(PRED, GT, "metric")["20m"]["mean_abs_error"] == pytest.approx(15.0)


def test_metric_flavour_is_nan_safe_and_drops_beyond_max_depth() -> None:
    gt = np.array([[NAN, 90.0, 5.0, 0.0]])
    pred = np.array([[3.0, 3.0, NAN, 3.0]])
    m = frame_metrics(pred, gt, "metric")["all"]
    assert m["valid_px"] == 0
    assert math.isnan(m["abs_rel"])


def test_aggregation_official_poisons_metric_skips() -> None:
    good_gt = np.array([[80.0, 20.0]])
    good_pred = np.array([[1.0, 25.0]])
    empty_gt = np.array([[NAN, 90.0]])  # official: clipped to 80 = max, excluded; metric: > 80 m
    official, metric = MetricAccumulator("official"), MetricAccumulator("metric")
    for acc in (official, metric):
        acc.add(good_pred, good_gt)
        acc.add(good_pred, empty_gt)
    assert math.isnan(official.result()["all"]["abs_rel"])
    res = metric.result()["all"]
    assert res["frames"] == 2 and res["frames_empty"] == 1
    # metric keeps both pixels of the good frame: (80, 1) and (20, 25)
    assert res["abs_rel"] == pytest.approx((79 / 80 + 5 / 20) / 2)


def test_official_mean_is_over_frames_not_pixels() -> None:
    acc = MetricAccumulator("official")
    acc.add(np.array([[30.0, 1.0]]), np.array([[20.0, 80.0]]))  # one pixel, error 10
    acc.add(np.array([[22.0, 22.0, 22.0, 1.0]]), np.array([[20.0, 20.0, 20.0, 80.0]]))  # three pixels, error 2
    assert acc.result()["all"]["mean_abs_error"] == pytest.approx((10 + 2) / 2)


def test_bad_flavour_and_shape_mismatch() -> None:
    with pytest.raises(ConfigError, match="unknown metric flavour 'kitti'"):
        frame_metrics(PRED, GT, "kitti")
    with pytest.raises(ConfigError, match=r"shape \(2, 2\) does not match ground-truth shape \(1, 2\)"):
        frame_metrics(PRED, GT[:1], "metric")

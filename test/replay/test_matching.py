"""Timestamp matching: nearest within tolerance, streaming, never by index."""

from __future__ import annotations

import numpy as np
import pytest

from e2depth_ros.errors import ConfigError
from e2depth_ros.replay.matching import TimestampMatcher

MS = 1_000_000


def _img(v: float) -> np.ndarray:
    return np.full((2, 2), v, np.float32)


def test_nearest_within_tolerance_and_missing_frames_do_not_shift_pairs() -> None:
    m = TimestampMatcher(tolerance_ns=10 * MS)
    out = []
    # GT at 0, 50, 100, 150 ms; the prediction for 50 ms is missing (a dropped window)
    for stamp in (0, 50, 100, 150):
        out += m.add_ground_truth(stamp * MS, _img(stamp))
    for stamp in (2, 98, 149, 400):
        out += m.add_prediction(stamp * MS, _img(stamp + 1000))
    out += m.finish()
    pairs = sorted((x.gt_stamp_ns // MS, x.pred_stamp_ns // MS) for x in out)
    assert pairs == [(0, 2), (100, 98), (150, 149)]
    assert m.matched == 3 and m.unmatched_gt == 1
    assert m.unmatched_predictions == 1  # the one at 400 ms
    by_gt = {x.gt_stamp_ns // MS: x for x in out}
    assert float(by_gt[100].pred_m[0, 0]) == 1098  # the prediction's own image travels with it
    assert by_gt[100].offset_ns == -2 * MS


def test_resolves_as_soon_as_decidable() -> None:
    m = TimestampMatcher(tolerance_ns=5 * MS)
    assert m.add_ground_truth(100 * MS, _img(0)) == []
    assert m.add_prediction(103 * MS, _img(1)) == []  # a closer one may still come
    got = m.add_prediction(106 * MS, _img(2))  # beyond 100 + 5 ms: decidable now
    assert [(x.gt_stamp_ns, x.pred_stamp_ns) for x in got] == [(100 * MS, 103 * MS)]
    late = m.add_ground_truth(104 * MS, _img(3))  # newest prediction 106 <= 104 + 5: wait
    assert late == []
    assert [x.pred_stamp_ns for x in m.finish()] == [103 * MS]


def test_bounded_memory_on_long_streams() -> None:
    m = TimestampMatcher(tolerance_ns=MS, retain_ns=100 * MS)
    for i in range(1000):
        m.add_prediction(i * 10 * MS, _img(i))
    assert m.retained <= 12  # only the last 100 ms are kept
    assert m.add_ground_truth(5 * MS, _img(0)) == []
    assert m.finish() == [] and m.unmatched_gt == 1  # too old: counted, not silently paired


def test_bad_tolerance() -> None:
    with pytest.raises(ConfigError, match="need 0 <= tolerance_ns <= retain_ns, got -1"):
        TimestampMatcher(-1)

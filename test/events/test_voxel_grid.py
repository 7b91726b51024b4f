"""Voxel grid against an independent slow reference (explicit loop), edge cases and normalisation."""

from __future__ import annotations

import numpy as np
import pytest

from e2depth_ros.errors import ConfigError
from e2depth_ros.events import voxel_grid
from e2depth_ros.events.voxel_grid import VoxelGridBuilder, events_to_voxel_grid, normalize_voxel_grid
from e2depth_ros.types import EventBatch, Window


def slow_voxels(x, y, t, p, bins, width, height, t0=None, t1=None):
    """V[b, y, x] = sum p * max(0, 1 - |t* - b|), one event at a time, in float64."""
    grid = np.zeros((bins, height, width))
    t0 = t[0] if t0 is None else t0
    t1 = t[-1] if t1 is None else t1
    span = (t1 - t0) or 1
    for xi, yi, ti, pi in zip(x, y, t, p, strict=True):
        xi, yi = int(xi), int(yi)
        if not (0 <= xi < width and 0 <= yi < height):
            continue
        ts = (bins - 1) * float(ti - t0) / span
        for b in range(bins):
            grid[b, yi, xi] += (1.0 if pi > 0 else -1.0) * max(0.0, 1.0 - abs(ts - b))
    return grid


def random_events(n, seed, width=13, height=7, sort=True):
    rng = np.random.default_rng(seed)
    t = rng.integers(10**15, 10**15 + 50_000_000, n)
    if sort:
        t = np.sort(t)
    return (
        rng.integers(0, width, n).astype(np.uint16),
        rng.integers(0, height, n).astype(np.uint16),
        t.astype(np.int64),
        (rng.integers(0, 2, n) * 2 - 1).astype(np.int8),
    )


@pytest.fixture(params=["flat", "per_bin"])
def accumulation(request, monkeypatch):
    """Both accumulation paths (production picks one by input size)."""
    monkeypatch.setattr(voxel_grid, "SMALL_INPUT_RATIO", 0 if request.param == "flat" else 10**9)
    return request.param


@pytest.mark.parametrize("bins", [1, 2, 5, 9])
@pytest.mark.parametrize("n", [1, 2, 300])
def test_matches_slow_reference(bins, n, accumulation):
    x, y, t, p = random_events(n, seed=bins * 100 + n)
    grid, dropped = events_to_voxel_grid(x, y, t, p, bins, 13, 7)
    assert grid.shape == (bins, 7, 13) and grid.dtype == np.float32 and dropped == 0
    np.testing.assert_allclose(grid, slow_voxels(x, y, t, p, bins, 13, 7), atol=1e-5)


def test_unsorted_input_uses_first_and_last_event_like_official():
    x, y, t, p = random_events(200, seed=5, sort=False)
    grid, _ = events_to_voxel_grid(x, y, t, p, 5, 13, 7)
    np.testing.assert_allclose(grid, slow_voxels(x, y, t, p, 5, 13, 7), atol=1e-5)


def test_window_time_normalisation(accumulation):
    x, y, t, p = random_events(300, seed=6)
    t_range = (int(t[0]) - 7_000_000, int(t[0]) + 50_000_000)
    grid, _ = events_to_voxel_grid(x, y, t, p, 5, 13, 7, t_range=t_range)
    np.testing.assert_allclose(grid, slow_voxels(x, y, t, p, 5, 13, 7, *t_range), atol=1e-5)
    # events before the window start only reach bin 0 (partial weight); none are lost or wrapped
    early = t.copy()
    early[:5] = t_range[0] - 30_000_000
    grid, _ = events_to_voxel_grid(x, y, early, p, 5, 13, 7, t_range=t_range)
    np.testing.assert_allclose(grid, slow_voxels(x, y, early, p, 5, 13, 7, *t_range), atol=1e-5)


def test_seconds_and_nanoseconds_agree_and_polarity_conventions():
    x, y, t, p = random_events(300, seed=7)
    grid_ns, _ = events_to_voxel_grid(x, y, t, p, 5, 13, 7)
    t_s = (t - t[0]) / 1e9 + 12.5
    p01 = (p > 0).astype(np.float64)
    grid_s, _ = events_to_voxel_grid(x.astype(np.float64), y.astype(np.float64), t_s, p01, 5, 13, 7)
    np.testing.assert_allclose(grid_s, grid_ns, atol=1e-5)


def test_out_of_bounds_are_dropped_and_counted_not_wrapped(accumulation):
    x, y, t, p = random_events(100, seed=8)
    x = x.astype(np.int64)
    y = y.astype(np.int64)
    x[:3] = [13, 40, -1]  # x beyond W would land in the next row in a flat index
    y[3:5] = [7, -2]
    grid, dropped = events_to_voxel_grid(x, y, t, p, 5, 13, 7)
    assert dropped == 5
    keep = np.ones(100, bool)
    keep[:5] = False
    np.testing.assert_allclose(grid, slow_voxels(x, y, t, p, 5, 13, 7, t[0], t[-1]), atol=1e-5)
    assert np.abs(grid).sum() > 0
    assert events_to_voxel_grid(x[keep], y[keep], t[keep], p[keep], 5, 13, 7, t_range=(t[0], t[-1]))[1] == 0


def test_single_timestamp_and_empty():
    grid, _ = events_to_voxel_grid(np.array([2]), np.array([1]), np.array([5]), np.array([1]), 5, 4, 3)
    assert grid[0, 1, 2] == 1 and np.count_nonzero(grid) == 1  # span 0 counts as 1: all weight in bin 0
    empty, dropped = events_to_voxel_grid(np.array([]), np.array([]), np.array([], np.int64), np.array([]), 5, 4, 3)
    assert not empty.any() and empty.shape == (5, 3, 4) and dropped == 0


def test_normalize_nonzero_cells_only():
    grid = np.zeros((2, 3, 3), np.float32)
    grid[0, 0, 0], grid[1, 2, 2], grid[1, 0, 1] = 1.0, 3.0, -2.0
    out = normalize_voxel_grid(grid)
    values = np.array([1.0, 3.0, -2.0])
    np.testing.assert_allclose(out[grid != 0], ((values - values.mean()) / values.std())[[0, 2, 1]], rtol=1e-6)
    assert np.count_nonzero(out) == 3 and grid[0, 0, 0] == 1.0  # input untouched
    constant = np.zeros((1, 2, 2), np.float32)
    constant[0, 0] = 2.0
    np.testing.assert_array_equal(normalize_voxel_grid(constant), constant)  # std == 0: unchanged


def test_builder_time_norm_and_config_errors():
    x, y, t, p = random_events(50, seed=9)
    window = Window(0, int(t[0]) - 1000, int(t[0]) + 50_000_000, EventBatch(x, y, t, p, 13, 7))
    raw_events, _ = VoxelGridBuilder(5, 13, 7, normalize=False).build(window)
    np.testing.assert_allclose(raw_events, slow_voxels(x, y, t, p, 5, 13, 7), atol=1e-5)
    raw_window, _ = VoxelGridBuilder(5, 13, 7, normalize=False, time_norm="window").build(window)
    np.testing.assert_allclose(
        raw_window, slow_voxels(x, y, t, p, 5, 13, 7, window.t_start_ns, window.t_end_ns), atol=1e-5
    )
    with pytest.raises(ConfigError, match="time_norm must be 'events' or 'window', got 'frames'"):
        VoxelGridBuilder(5, 13, 7, time_norm="frames")
    with pytest.raises(ConfigError, match="num_bins, width, height >= 1, got 0, 13, 7"):
        VoxelGridBuilder(0, 13, 7)

"""Our voxel grids reproduce the official E2Depth code's grids on the fixture windows (manifest tolerances)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from e2depth_ros.events import voxel_grid
from e2depth_ros.events.voxel_grid import VoxelGridBuilder, events_to_voxel_grid, normalize_voxel_grid
from e2depth_ros.types import EventBatch, Window

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "official_fixture"
MANIFEST = json.loads((FIXTURE / "manifest.json").read_text())
H, W = MANIFEST["sensor"]["height"], MANIFEST["sensor"]["width"]
BINS = MANIFEST["model_config"]["num_bins"]


def close(got: np.ndarray, ref: np.ndarray, key: str) -> None:
    tol = MANIFEST["tolerances"][key]
    assert got.dtype == np.float32
    assert got.shape == ref.shape
    excess = np.abs(got.astype(np.float64) - ref) - (tol["atol"] + tol["rtol"] * np.abs(ref))
    assert excess.max() <= 0, f"{key}: worst excess {excess.max():.3g}"
    assert np.array_equal(got != 0, ref != 0), f"{key}: zero pattern differs"


@pytest.fixture(params=["flat", "per_bin"])
def accumulation(request, monkeypatch):
    """Run each test through both accumulation paths (chosen by input size in production)."""
    monkeypatch.setattr(voxel_grid, "SMALL_INPUT_RATIO", 0 if request.param == "flat" else 10**9)
    return request.param


@pytest.mark.parametrize("k", range(MANIFEST["steps"]))
def test_raw_and_normalised_grids_match_official(k, accumulation):
    ev = np.load(FIXTURE / f"events_{k:02d}.npy")
    t, x, y, p = ev[:, 0], ev[:, 1], ev[:, 2], ev[:, 3]
    grid, dropped = events_to_voxel_grid(x, y, t, p, BINS, W, H)
    assert dropped == 0
    close(grid, np.load(FIXTURE / "voxels_raw.npy")[k], "voxels_raw")
    close(normalize_voxel_grid(grid), np.load(FIXTURE / "voxels.npy")[k], "voxels")


@pytest.mark.parametrize("k", range(MANIFEST["steps"]))
def test_builder_on_int_ns_window_matches_official(k, accumulation):
    """The pipeline path: int64 ns, int8 ±1, uint16 coordinates, through a Window and the builder."""
    ev = np.load(FIXTURE / f"events_{k:02d}.npy")
    t_ns = np.round(ev[:, 0] * 1e9).astype(np.int64)
    events = EventBatch(
        ev[:, 1].astype(np.uint16),
        ev[:, 2].astype(np.uint16),
        t_ns,
        np.where(ev[:, 3] > 0, 1, -1).astype(np.int8),
        W,
        H,
    )
    info = MANIFEST["windows"][k]
    window = Window(k, round(info["window_start"] * 1e9), round(info["window_end"] * 1e9), events)
    grid, dropped = VoxelGridBuilder(BINS, W, H).build(window)
    assert dropped == 0
    close(grid, np.load(FIXTURE / "voxels.npy")[k], "voxels")

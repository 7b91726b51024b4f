"""Small MVSEC-layout mcap bags for the playback and recovery tests (imported by path, not collected).

Written with the simulator's bag writer (events as our encoder's raw CDR, 32FC1 depth,
camera_info), from a seeded random scene: uniform events with a drifting dense band, so
windows differ, and depth frames exactly at ``t0 + k * frame_period``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from e2depth_ros.types import EventBatch

T0_NS = 1_600_000_000 * 10**9


def random_scene(seconds: float, width: int, height: int, *, rate_hz: float = 20_000.0, seed: int = 0) -> EventBatch:
    """Time-sorted events: half uniform noise, half a vertical band sweeping right."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate_hz)
    t = np.sort(rng.integers(0, int(seconds * 1e9), n)).astype(np.int64) + T0_NS
    band = (((t - T0_NS) / 1e9 * width / seconds).astype(np.int64) + rng.integers(0, 6, n)) % width
    x = np.where(rng.random(n) < 0.5, band, rng.integers(0, width, n)).astype(np.uint16)
    y = rng.integers(0, height, n).astype(np.uint16)
    p = np.where(rng.random(n) < 0.5, -1, 1).astype(np.int8)
    return EventBatch(x, y, t, p, width, height, "davis_left_optical")


def write_scene_bag(
    path: Path,
    *,
    seconds: float = 1.0,
    width: int = 64,
    height: int = 48,
    frame_period_ns: int = 50_000_000,
    seed: int = 0,
    cy: float | None = None,
    mounting: tuple[float, float] | None = None,
) -> Path:
    """A rosbag2 mcap directory; depth frames at ``T0 + k * frame_period_ns`` for k >= 1.

    Its camera_info has f = 0.65 width and the principal point at the centre (row ``cy`` if given).
    ``mounting``: (camera height m, pitch deg), latched on /tf_static as the simulator's bags do.
    """
    from e2depth_ros.sim.bag_writer import write_bag

    rng = np.random.default_rng(seed + 1)
    events = random_scene(seconds, width, height, seed=seed)
    stamps = T0_NS + frame_period_ns * np.arange(1, int(seconds * 1e9) // frame_period_ns + 1, dtype=np.int64)
    yy, xx = np.mgrid[0:height, 0:width]
    depth = np.stack([(4.0 + 20.0 * xx / width + 0.5 * k + 0.1 * yy).astype(np.float32) for k in range(stamps.size)])
    depth[:, : height // 8] = np.nan  # invalid rows, as a sky
    cy = height / 2 if cy is None else cy
    meta = {"fx": 0.65 * width, "fy": 0.65 * width, "cx": width / 2, "cy": cy, "width": width, "height": height}
    if mounting is not None:
        meta.update(camera_height_m=mounting[0], camera_pitch_bias_deg=mounting[1])
    return write_bag(path, events, depth, stamps, meta, rng)


def mcap_file(bag: Path) -> Path:
    return bag if bag.suffix == ".mcap" else next(bag.glob("*.mcap"))

"""Fixtures of the node tests: a tiny random-weight checkpoint and a synthetic moving-bar event scene."""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np
import pytest

from e2depth_ros.types import EventBatch

WIDTH, HEIGHT = 64, 48
MS = 1_000_000


def moving_bar(
    t0_ns: int,
    duration_ns: int,
    *,
    width: int = WIDTH,
    height: int = HEIGHT,
    seed: int = 0,
    frame_id: str = "davis_left",
) -> EventBatch:
    """A vertical bar (8 px wide) sweeping right at 400 px/s, one edge event per second row every 1 ms,
    plus 10 % uniform noise: a dense, time-sorted stream of about 50 k events/s at 64 x 48."""
    rng = np.random.default_rng(seed)
    steps = np.arange(0, duration_ns, MS, dtype=np.int64)
    rows = np.arange(0, height, 2, dtype=np.int64)
    lead = ((t0_ns + steps) * 400 // 1_000_000_000) % width
    trail = (lead - 8) % width
    shape = (steps.size, rows.size, 2)  # (time step, row, edge): time-sorted when flattened
    t = np.broadcast_to((t0_ns + steps)[:, None, None], shape).reshape(-1)
    x = np.broadcast_to(np.stack([lead, trail], -1)[:, None, :], shape).reshape(-1)
    y = np.broadcast_to(rows[None, :, None], shape).reshape(-1)
    p = np.broadcast_to(np.array([1, -1], np.int8)[None, None, :], shape).reshape(-1)
    n_noise = t.size // 10
    t_all = np.concatenate([t, t0_ns + rng.integers(0, duration_ns, n_noise)])
    x_all = np.concatenate([x, rng.integers(0, width, n_noise)])
    y_all = np.concatenate([y, rng.integers(0, height, n_noise)])
    p_all = np.concatenate([p, np.where(rng.random(n_noise) < 0.5, -1, 1)])
    idx = np.argsort(t_all, kind="stable")
    return EventBatch(
        x_all[idx].astype(np.uint16),
        y_all[idx].astype(np.uint16),
        t_all[idx].astype(np.int64),
        p_all[idx].astype(np.int8),
        width,
        height,
        frame_id,
    )


def split_by_time(batch: EventBatch, t0_ns: int, period_ns: int) -> list[EventBatch]:
    """Message-sized batches covering ``[t0 + k period, t0 + (k+1) period)`` (like driver packets)."""
    k = (batch.t - t0_ns) // period_ns
    bounds = np.searchsorted(k, np.arange(int(k[-1]) + 2), side="left")
    return [batch.slice(int(a), int(b)) for a, b in itertools.pairwise(bounds.tolist()) if b > a]


def write_calibration(path, width: int, height: int, cy: float | None = None):
    """A camera_calibration YAML with f = 0.65 width, the principal point at the centre (or row ``cy``), undistorted."""
    f, cx, cy = round(0.65 * width, 1), width / 2, height / 2 if cy is None else cy
    path.write_text(
        f"image_width: {width}\nimage_height: {height}\ncamera_name: test\n"
        f"camera_matrix: {{rows: 3, cols: 3, data: [{f}, 0, {cx}, 0, {f}, {cy}, 0, 0, 1]}}\n"
        "distortion_model: plumb_bob\n"
        "distortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}\n"
        "rectification_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}\n"
        f"projection_matrix: {{rows: 3, cols: 4, data: [{f}, 0, {cx}, 0, 0, {f}, {cy}, 0, 0, 0, 1, 0]}}\n"
    )
    return path


@pytest.fixture(name="write_calibration", scope="session")
def _write_calibration_fixture():
    return write_calibration


@pytest.fixture(scope="session")
def scene() -> SimpleNamespace:
    return SimpleNamespace(moving_bar=moving_bar, split=split_by_time, width=WIDTH, height=HEIGHT, ms=MS)


@pytest.fixture(scope="session")
def transform_stamped():
    """``make(parent, child, xyz, q)``: a geometry_msgs/TransformStamped, as /tf_static carries them."""
    from geometry_msgs.msg import Quaternion, Transform, TransformStamped, Vector3
    from std_msgs.msg import Header

    def make(parent: str, child: str, xyz=(0.0, 0.0, 0.0), q=(0.0, 0.0, 0.0, 1.0)) -> TransformStamped:
        translation = Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))
        rotation = Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
        return TransformStamped(
            header=Header(frame_id=parent),
            child_frame_id=child,
            transform=Transform(translation=translation, rotation=rotation),
        )

    return make

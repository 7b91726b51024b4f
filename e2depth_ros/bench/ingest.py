"""``e2depth bench`` section ``ingest``: event decoding and voxel grids against in-run baselines.

Data: DAVIS346-sized (346 x 260) 50 ms windows of 10k, 100k and 1M uniformly
random events (``--quick``: 10k and 100k).  Baselines, measured on the same
bytes / events in the same process:

* ``dvs_msgs`` decode vs ``rclpy.serialization.deserialize_message`` plus
  conversion of the message's event list to numpy (falls back to rosbags'
  ``deserialize_cdr`` when the ``dvs_msgs`` Python package is not built).
  The Python-object baseline takes seconds per million events, so above 100k
  events it is timed on the first 100k events of the same data (a rate).
* EventPacket encodings: absolute throughput (no ROS baseline decodes them).
* voxel grid vs the straightforward official-style torch ``index_add_`` code,
  run with one torch thread like the single-threaded numpy path.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterator

import numpy as np

import msg_adapters as ma
from e2depth_ros.bench.result import Result, best_of
from e2depth_ros.events.voxel_grid import events_to_voxel_grid
from e2depth_ros.types import EventBatch

__all__ = ["run", "torch_reference_voxel_grid"]

log = logging.getLogger("e2depth.bench.ingest")
SECTION = "ingest"
WIDTH, HEIGHT, BINS = 346, 260, 5
WINDOW_NS = 50_000_000
BASELINE_MAX_EVENTS = 100_000


def davis_window(n: int, seed: int = 0) -> EventBatch:
    """n random events in one 50 ms window on a 346x260 sensor (µs-resolution times)."""
    rng = np.random.default_rng(seed)
    t = 1_500_000_000_000_000_000 + np.sort(rng.integers(0, WINDOW_NS // 1000, n)) * 1000
    return EventBatch(
        rng.integers(0, WIDTH, n).astype(np.uint16),
        rng.integers(0, HEIGHT, n).astype(np.uint16),
        t.astype(np.int64),
        (rng.integers(0, 2, n) * 2 - 1).astype(np.int8),
        WIDTH,
        HEIGHT,
        "davis_left",
    )


def _dvs_baseline() -> tuple[str, Callable[[bytes], object]]:
    """(name, fn) deserializing a dvs_msgs EventArray into Python objects and then numpy arrays."""
    try:
        from dvs_msgs.msg import EventArray
        from rclpy.serialization import deserialize_message

        def deserialize(raw: bytes) -> list:
            return deserialize_message(raw, EventArray).events

        name = "rclpy deserialize_message + numpy"
    except ImportError:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        store = get_typestore(Stores.ROS2_HUMBLE)
        store.register(
            get_types_from_msg("uint16 x\nuint16 y\nbuiltin_interfaces/Time ts\nbool polarity\n", "dvs_msgs/msg/Event")
            | get_types_from_msg(
                "std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n", ma.DVS_EVENT_ARRAY
            )
        )

        def deserialize(raw: bytes) -> list:
            return store.deserialize_cdr(raw, ma.DVS_EVENT_ARRAY).events

        name = "rosbags deserialize_cdr + numpy (dvs_msgs not built)"

    def to_numpy(raw: bytes) -> object:
        events = deserialize(raw)
        return (
            np.array([e.x for e in events], np.uint16),
            np.array([e.y for e in events], np.uint16),
            np.array([e.ts.sec * 1_000_000_000 + e.ts.nanosec for e in events], np.int64),
            np.array([1 if e.polarity else -1 for e in events], np.int8),
        )

    return name, to_numpy


def torch_reference_voxel_grid(batch: EventBatch, num_bins: int = BINS) -> object:
    """The official ``events_to_voxel_grid_pytorch`` recipe (N x 4 tensor, ``index_add_``), CPU."""
    import torch

    ev = torch.from_numpy(
        np.stack([(batch.t - batch.t[0]) / 1e9, batch.x, batch.y, (batch.p > 0)], axis=1).astype(np.float64)
    )
    w, h = batch.width, batch.height
    grid = torch.zeros(num_bins, h, w, dtype=torch.float32).flatten()
    first, last = ev[0, 0], ev[-1, 0]
    span = last - first
    if span == 0:
        span = 1.0
    ev[:, 0] = (num_bins - 1) * (ev[:, 0] - first) / span
    ts, xs, ys, pols = ev[:, 0], ev[:, 1].long(), ev[:, 2].long(), ev[:, 3].float()
    pols[pols == 0] = -1
    tis = torch.floor(ts)
    tis_long = tis.long()
    dts = ts - tis
    vals_left = pols * (1.0 - dts.float())
    vals_right = pols * dts.float()
    valid = (tis < num_bins) & (tis >= 0)
    grid.index_add_(0, xs[valid] + ys[valid] * w + tis_long[valid] * w * h, vals_left[valid])
    valid = (tis + 1 < num_bins) & (tis >= 0)
    grid.index_add_(0, xs[valid] + ys[valid] * w + (tis_long[valid] + 1) * w * h, vals_right[valid])
    return grid.view(num_bins, h, w)


@contextlib.contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    """Time the torch reference single-threaded like our numpy path (restores the setting)."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _rate(n: int, seconds: float) -> float:
    return n / seconds / 1e6


def run(quick: bool) -> list[Result]:
    """Measure decode and voxel-grid throughput for each window size; see the module docstring."""
    sizes = [10_000, 100_000] if quick else [10_000, 100_000, 1_000_000]
    repeat = 3 if quick else 5
    baseline_name, baseline = _dvs_baseline()
    results: list[Result] = []
    for n in sizes:
        batch = davis_window(n)
        label = f"{n // 1000}k" if n < 1_000_000 else f"{n // 1_000_000}M"

        raw = ma.encode_event_array(batch)
        ours = _rate(n, best_of(lambda raw=raw: ma.decode(ma.DVS_EVENT_ARRAY, raw), repeat))
        n_base = min(n, BASELINE_MAX_EVENTS)
        raw_base = raw if n_base == n else ma.encode_event_array(batch.slice(0, n_base))
        base = _rate(n_base, best_of(lambda raw_base=raw_base: baseline(raw_base), 1 if n_base > 10_000 else repeat))
        results.append(
            Result(
                SECTION,
                f"decode dvs_msgs {label}",
                ours,
                "Mev/s",
                base,
                baseline_name,
                ours / base,
                {"baseline_events": n_base, "target": ">= 200 Mev/s and >= 800x"},
            )
        )

        for encoding in ("libcaer_cmp", "evt3", "libcaer", "mono"):
            events = (
                batch
                if encoding != "evt3"
                else EventBatch(batch.x, batch.y, batch.t - batch.t[0] + 1_000_000, batch.p, WIDTH, HEIGHT)
            )
            raw = ma.encode_event_packet(events, encoding)
            decoder = ma.StreamDecoder(ma.EVENT_PACKET)
            rate = _rate(n, best_of(lambda raw=raw, decoder=decoder: decoder.decode(raw), repeat))
            extra = {"bytes_per_event": len(raw) / n}
            if encoding in ("libcaer_cmp", "evt3"):
                extra["target"] = ">= 50 Mev/s"
            results.append(Result(SECTION, f"decode {encoding} {label}", rate, "Mev/s", extra=extra))

        args = (batch.x, batch.y, batch.t, batch.p, BINS, WIDTH, HEIGHT)
        ours_ms = best_of(lambda args=args: events_to_voxel_grid(*args), repeat) * 1e3
        with _torch_threads(1):
            ref_ms = best_of(lambda batch=batch: torch_reference_voxel_grid(batch), repeat) * 1e3
        results.append(
            Result(
                SECTION,
                f"voxel grid {label}",
                ours_ms,
                "ms",
                ref_ms,
                "torch index_add_ (official recipe)",
                ref_ms / ours_ms,
                {"target": ">= 3x at 1M"},
            )
        )
        log.info("ingest: %s events done", label)
    return results

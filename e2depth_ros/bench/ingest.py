"""``e2depth bench`` section ``ingest``: event decoding and voxel grids against in-run baselines.

Decoding, measured on the same bytes in the same process:

* **Message-size sweep** (10, 100, 1k, 10k, 100k events; ``--quick``: 10, 1k,
  10k) per message type: ``dvs_msgs`` and the four EventPacket encodings.
  Each line gives the compiled decoders (numba scans, the default), the numpy
  fallback (``E2DEPTH_NO_NUMBA=1``) as the baseline, the cost per message and
  rclpy's ``deserialize_message``.  For ``dvs_msgs`` rclpy's rate includes the
  conversion of the event list to numpy (falls back to rosbags'
  ``deserialize_cdr`` when the ``dvs_msgs`` Python package is not built); for
  EventPacket it is the envelope alone, since no ROS code decodes the payload.
  Data: DAVIS346 (346 x 260) events, uniformly random in a 50 ms window.
* **Driver-like stream**: one StreamDecoder per stream, as the node keeps one
  per topic (reset between passes, as a bag loop); 60 consecutive messages of
  300 to 3000 events (uniformly drawn) cut from one time-sorted 1.65 Mev/s
  stream, each encoded as its driver does (libcaer ``time_base`` = the
  message's first event time; evt3 on the sensor clock, state carried).

Voxel grids: 50 ms windows of 10k, 100k and 1M events (``--quick``: 10k and
100k) against the straightforward official-style torch ``index_add_`` code,
run with one torch thread like the single-threaded numpy path.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import os
import platform
from collections.abc import Callable, Iterator

import numpy as np

import msg_adapters as ma
from e2depth_ros.bench.result import Result, best_of
from e2depth_ros.events.voxel_grid import events_to_voxel_grid
from e2depth_ros.types import EventBatch
from msg_adapters import backend

__all__ = ["decode_all", "driver_stream", "run", "torch_reference_voxel_grid"]

log = logging.getLogger("e2depth.bench.ingest")
SECTION = "ingest"
WIDTH, HEIGHT, BINS = 346, 260, 5
WINDOW_NS = 50_000_000
#: message types of the decode lines, by short name
TYPES = {
    "dvs_msgs": ma.DVS_EVENT_ARRAY,
    "evt3": ma.EVENT_PACKET,
    "libcaer_cmp": ma.EVENT_PACKET,
    "libcaer": ma.EVENT_PACKET,
    "mono": ma.EVENT_PACKET,
}
SWEEP = (10, 100, 1_000, 10_000, 100_000)
QUICK_SWEEP = (10, 1_000, 10_000)
#: per-message event counts of the driver-like stream (libcaer_driver / metavision_driver at about 1 kHz)
DRIVER_SIZES = (300, 3_000)
DRIVER_MESSAGES = 60
EVT3_CLOCK_NS = 1_000_000_000  # evt3 carries sensor time since camera start, not absolute time
#: decode timing: best of many short rounds, the least noisy estimate on a shared machine
TIMING_S = 0.005
DECODE_ROUNDS = 15


def davis_window(n: int, seed: int = 0, t0: int = 1_500_000_000_000_000_000, span_ns: int = WINDOW_NS) -> EventBatch:
    """n random events in one window of ``span_ns`` from ``t0`` on a 346x260 sensor (µs-resolution times)."""
    rng = np.random.default_rng(seed)
    t = t0 + np.sort(rng.integers(0, span_ns // 1000, n)) * 1000
    return EventBatch(
        rng.integers(0, WIDTH, n).astype(np.uint16),
        rng.integers(0, HEIGHT, n).astype(np.uint16),
        t.astype(np.int64),
        (rng.integers(0, 2, n) * 2 - 1).astype(np.int8),
        WIDTH,
        HEIGHT,
        "davis_left",
    )


def encode(kind: str, batch: EventBatch, seq: int = 0) -> bytes:
    """``batch`` as the message of ``kind`` (a :data:`TYPES` key), as its driver writes it."""
    if kind == "dvs_msgs":
        return ma.encode_event_array(batch)
    return ma.encode_event_packet(batch, kind, seq=seq)


def driver_stream(kind: str, n_messages: int = DRIVER_MESSAGES, seed: int = 1) -> tuple[list[bytes], EventBatch]:
    """Consecutive messages of :data:`DRIVER_SIZES` events cut from one stream, and the stream itself.

    The stream runs at 1.65 Mev/s (the mean message size at 1 kHz); evt3 times
    are on a sensor clock from 1 s, the others absolute.
    """
    rng = np.random.default_rng(seed)
    sizes = rng.integers(DRIVER_SIZES[0], DRIVER_SIZES[1] + 1, n_messages)
    total = int(sizes.sum())
    t0 = EVT3_CLOCK_NS if kind == "evt3" else 1_500_000_000_000_000_000
    stream = davis_window(total, seed, t0=t0, span_ns=n_messages * 1_000_000)
    cuts = itertools.pairwise(np.concatenate(([0], np.cumsum(sizes))).tolist())
    return [encode(kind, stream.slice(a, b), seq) for seq, (a, b) in enumerate(cuts)], stream


@contextlib.contextmanager
def numpy_decoders() -> Iterator[None]:
    """Decoders built inside run the numpy fallback (``E2DEPTH_NO_NUMBA``, read at construction)."""
    previous = os.environ.get(backend.NO_NUMBA_ENV)
    os.environ[backend.NO_NUMBA_ENV] = "1"
    try:
        yield
    finally:
        if previous is None:
            del os.environ[backend.NO_NUMBA_ENV]
        else:
            os.environ[backend.NO_NUMBA_ENV] = previous


def _decoder(kind: str, compiled: bool) -> ma.StreamDecoder:
    with contextlib.nullcontext() if compiled else numpy_decoders():
        return ma.StreamDecoder(TYPES[kind])


def _cpu() -> str:
    """CPU model and the vector extensions that matter for these numbers (from /proc/cpuinfo on Linux)."""
    try:
        info = open("/proc/cpuinfo").read()  # noqa: SIM115
    except OSError:
        return platform.processor() or platform.machine()
    model = next((line.split(":", 1)[1].strip() for line in info.splitlines() if line.startswith("model name")), "?")
    flags = next((line.split(":", 1)[1].split() for line in info.splitlines() if line.startswith("flags")), [])
    has = ",".join(f for f in ("avx2", "avx512f", "amx_bf16") if f in flags) or "no avx2"
    return f"{model} x{os.cpu_count()} ({has}), load average {os.getloadavg()[0]:.1f}"


def ros_baselines() -> tuple[str, dict[str, Callable[[bytes], object]]]:
    """(name, kind -> fn): rclpy's deserialisation of each message type, the reference the decoders replace.

    ``dvs_msgs``: ``deserialize_message`` plus conversion of the event list to
    numpy; EventPacket: ``deserialize_message`` and a numpy view of the payload
    bytes (no ROS code decodes the payload).  Without the built interface
    packages, rosbags' ``deserialize_cdr`` stands in.
    """
    try:
        from dvs_msgs.msg import EventArray
        from event_camera_msgs.msg import EventPacket
        from rclpy.serialization import deserialize_message

        def events(raw: bytes) -> list:
            return deserialize_message(raw, EventArray).events

        def packet(raw: bytes) -> object:
            return np.frombuffer(deserialize_message(raw, EventPacket).events, np.uint8)

        name = "rclpy deserialize_message"
    except ImportError:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        store = get_typestore(Stores.ROS2_HUMBLE)
        interfaces = os.path.join(os.path.dirname(ma.__file__), "interfaces")
        types = {}
        for pkg, msg in (("dvs_msgs", "Event"), ("dvs_msgs", "EventArray"), ("event_camera_msgs", "EventPacket")):
            with open(os.path.join(interfaces, pkg, "msg", f"{msg}.msg")) as f:
                types |= get_types_from_msg(f.read(), f"{pkg}/msg/{msg}")
        store.register(types)

        def events(raw: bytes) -> list:
            return store.deserialize_cdr(raw, ma.DVS_EVENT_ARRAY).events

        def packet(raw: bytes) -> object:
            return store.deserialize_cdr(raw, ma.EVENT_PACKET).events

        name = "rosbags deserialize_cdr (interface packages not built)"

    def to_numpy(raw: bytes) -> object:
        evs = events(raw)
        return (
            np.array([e.x for e in evs], np.uint16),
            np.array([e.y for e in evs], np.uint16),
            np.array([e.ts.sec * 1_000_000_000 + e.ts.nanosec for e in evs], np.int64),
            np.array([1 if e.polarity else -1 for e in evs], np.int8),
        )

    return name, {kind: to_numpy if kind == "dvs_msgs" else packet for kind in TYPES}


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


def _label(n: int) -> str:
    return f"{n // 1_000_000}M" if n >= 1_000_000 else f"{n // 1000}k" if n >= 1000 else str(n)


def _sweep(quick: bool, repeat: int) -> list[Result]:
    """Compiled vs numpy vs rclpy per message type and message size (see the module docstring)."""
    base_name, baselines = ros_baselines()
    results = []
    for n in QUICK_SWEEP if quick else SWEEP:
        batch = davis_window(n, seed=n)
        for kind in TYPES:
            events = batch if kind != "evt3" else EventBatch(*_on_sensor_clock(batch), WIDTH, HEIGHT, batch.frame_id)
            raw = encode(kind, events)
            times = {}
            for path in ("compiled", "numpy"):
                decoder = _decoder(kind, path == "compiled")
                times[path] = best_of(lambda raw=raw, d=decoder: d.decode(raw), repeat, TIMING_S)
            ros = best_of(lambda raw=raw, fn=baselines[kind]: fn(raw), repeat if n <= 1000 else 1, TIMING_S)
            ours, numpy_rate = _rate(n, times["compiled"]), _rate(n, times["numpy"])
            extra = {
                "us_per_msg": times["compiled"] * 1e6,
                "numpy_us_per_msg": times["numpy"] * 1e6,
                "rclpy_Mev_s": _rate(n, ros),
                "x_rclpy": ros / times["compiled"],
                "bytes_per_event": len(raw) / n,
            }
            if kind == "dvs_msgs" and n == 100_000:
                extra["target"] = ">= 200 Mev/s and >= 800x rclpy"
            elif n == 10_000:
                extra["target"] = ">= 100 Mev/s"
            elif n == 10:
                extra["target"] = "<= 5 us per message"
            name = f"decode {kind} {_label(n)}"
            results.append(Result(SECTION, name, ours, "Mev/s", numpy_rate, "numpy fallback", ours / numpy_rate, extra))
        log.info("ingest: %s-event messages done (rclpy baseline: %s)", _label(n), base_name)
    return results


def _on_sensor_clock(batch: EventBatch) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, t, p) with times moved to a sensor clock from :data:`EVT3_CLOCK_NS`, as evt3 carries them."""
    return batch.x, batch.y, batch.t - batch.t[0] + EVT3_CLOCK_NS, batch.p


def decode_all(decoder: ma.StreamDecoder, messages: list[bytes]) -> list[EventBatch]:
    """Decode a stream's messages in order from its start (``reset()``, as a bag loop does)."""
    decoder.reset()
    return [decoder.decode(raw) for raw in messages]


def _driver_streams(repeat: int) -> list[Result]:
    """Driver-like streams, one StreamDecoder per stream (reset between passes), compiled vs numpy."""
    results = []
    for kind in TYPES:
        messages, stream = driver_stream(kind)
        times = {}
        for compiled in (True, False):
            decoder = _decoder(kind, compiled)  # one per stream, for every pass, as the node keeps its own
            run_once = lambda d=decoder, msgs=messages: decode_all(d, msgs)  # noqa: E731
            times["compiled" if compiled else "numpy"] = best_of(run_once, repeat, TIMING_S)
        n = len(stream)
        ours, numpy_rate = _rate(n, times["compiled"]), _rate(n, times["numpy"])
        extra = {
            "messages": len(messages),
            "events_per_msg": n / len(messages),
            "us_per_msg": times["compiled"] / len(messages) * 1e6,
            "target": ">= 50 Mev/s",
        }
        name = f"decode {kind} driver-like stream"
        results.append(Result(SECTION, name, ours, "Mev/s", numpy_rate, "numpy fallback", ours / numpy_rate, extra))
    log.info("ingest: driver-like streams done")
    return results


def _voxel_grids(quick: bool, repeat: int) -> list[Result]:
    results = []
    for n in [10_000, 100_000] if quick else [10_000, 100_000, 1_000_000]:
        batch = davis_window(n)
        args = (batch.x, batch.y, batch.t, batch.p, BINS, WIDTH, HEIGHT)
        ours_ms = best_of(lambda args=args: events_to_voxel_grid(*args), repeat) * 1e3
        with _torch_threads(1):
            ref_ms = best_of(lambda batch=batch: torch_reference_voxel_grid(batch), repeat) * 1e3
        results.append(
            Result(
                SECTION,
                f"voxel grid {_label(n)}",
                ours_ms,
                "ms",
                ref_ms,
                "torch index_add_ (official recipe)",
                ref_ms / ours_ms,
                {"target": ">= 3x at 1M"},
            )
        )
    log.info("ingest: voxel grids done")
    return results


def run(quick: bool) -> list[Result]:
    """Decode sweep, driver-like streams and voxel grids; see the module docstring."""
    spent = ma.warmup()
    log.info(
        "ingest: %s; numba %s (scans ready in %.2f s)",
        _cpu(),
        "on" if backend.enabled() else "off",
        sum(spent.values()),
    )
    rounds = DECODE_ROUNDS // 3 if quick else DECODE_ROUNDS
    return [*_sweep(quick, rounds), *_driver_streams(rounds), *_voxel_grids(quick, 3 if quick else 5)]

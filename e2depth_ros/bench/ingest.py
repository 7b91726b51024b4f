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

Decode timing (:class:`CallSampler`, :class:`PassSampler`): the paths of a
line (compiled, numpy, rclpy) are timed in turn, round-robin, in batches of
about 100 µs (a stream pass message by message), and every line is timed in
6 slices (``--quick``: 4) spread over the run.  A line reports the minimum per message
(the achievable cost: a batch this short is rarely preempted) and the median
(what the machine's load makes of it); its ratios are of the minima, with the
median ratio beside them.

Voxel grids: 50 ms windows of 10k, 100k and 1M events (``--quick``: 10k and
100k) against the straightforward official-style torch ``index_add_`` code,
run with one torch thread like the single-threaded numpy path.

Standstill activity: the standstill hold's per-window count of structured events
(:func:`~e2depth_ros.standstill_hold.window_activity`) on the same windows, against
the voxel grid of that window (the stage it runs next to); the ratio is its cost
relative to the grid.

Ground scale: the stage's ``update`` + ``apply`` on one 346 x 260 depth image (a flat road
seen from 1.6 m under a noisy facade), with and without the column rule, against the voxel
grid of a 100k-event window; the ratio is its cost relative to the grid.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import logging
import os
import platform
import statistics
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

import msg_adapters as ma
from e2depth_ros.bench.result import Result, best_of
from e2depth_ros.depth_encoding import DepthEncoding
from e2depth_ros.events.voxel_grid import events_to_voxel_grid
from e2depth_ros.ground_scale import GroundScale, GroundScaleConfig
from e2depth_ros.standstill_hold import window_activity
from e2depth_ros.types import EventBatch, Window, new_event_batch
from msg_adapters import backend

__all__ = [
    "CallSampler",
    "PassSampler",
    "Timing",
    "decode_all",
    "driver_stream",
    "run",
    "spread",
    "take_turns",
    "timed_pass",
    "torch_reference_voxel_grid",
]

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
#: the decoder paths of every decode line (rclpy is the third); the numpy fallback is the baseline of the ratios
PATHS = ("compiled", "numpy")
QUICK_SWEEP = (10, 1_000, 10_000)
#: per-message event counts of the driver-like stream (libcaer_driver / metavision_driver at about 1 kHz)
DRIVER_SIZES = (300, 3_000)
DRIVER_MESSAGES = 60
EVT3_CLOCK_NS = 1_000_000_000  # evt3 carries sensor time since camera start, not absolute time
#: decode timing (see :class:`CallSampler`): wall time of one batch of calls, each line's budget in all
BATCH_S = 100e-6
LINE_BUDGET_S = 0.5
QUICK_LINE_BUDGET_S = 0.12
#: a path whose (second) call takes longer is timed in its two warm-up calls only
SLOW_CALL_S = 0.02
#: rounds at least of every turn of a line (see :func:`take_turns`; batches, stream passes), and the turns of a
#: line over the run (full, --quick)
MIN_ROUNDS = 5
PASS_MIN_ROUNDS = 2
TURNS = (6, 4)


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


@dataclass(frozen=True, slots=True)
class Timing:
    """Seconds per call (or per pass) of one path: the minimum and the median over its samples, and how many."""

    best: float
    median: float
    samples: int


def take_turns(steps: dict[str, Callable[[], float]], budget_s: float, min_rounds: int | None = None) -> None:
    """Run the steps in turn, the order rotating every round, until they have used ``budget_s`` and ``min_rounds``.

    A step times one batch, keeps its sample and returns the seconds it took.
    ``min_rounds`` defaults to :data:`MIN_ROUNDS`.
    """
    min_rounds = MIN_ROUNDS if min_rounds is None else min_rounds
    names, spent, rounds = list(steps), 0.0, 0
    while names and (rounds < min_rounds or spent < budget_s):
        first = rounds % len(names)
        for name in names[first:] + names[:first]:
            spent += steps[name]()
        rounds += 1


def _time_calls(fn: Callable[[], object], n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return time.perf_counter() - start


class CallSampler:
    """Per-call samples of the paths of one line, timed in turns (:func:`take_turns`) in batches of about BATCH_S.

    Why: on a loaded machine the scheduler takes the core away for
    milliseconds at a time, so an average over a few milliseconds measures
    mostly the preemptions.  A batch of about 100 µs is rarely preempted: the
    minimum over many batches is the achievable cost, the median shows what
    the load makes of it.  Taking the paths in turn exposes them to the same
    load, so the ratios of a line compare like with like; :func:`spread`
    runs every line in several turns over the whole run.  Construction calls
    each path twice (warm-up: lazy imports, a first output block) and sizes
    its batches from a third call; a path whose second call takes over
    :data:`SLOW_CALL_S` (rclpy on large ``dvs_msgs`` messages) keeps those two
    calls as its samples and is not run again.
    """

    def __init__(self, paths: dict[str, Callable[[], object]]) -> None:
        self.paths = paths
        self.samples: dict[str, list[float]] = {name: [] for name in paths}
        self.calls: dict[str, int] = {}  # calls per batch of the paths that take turns
        for name, fn in paths.items():
            first, once = _time_calls(fn, 1), _time_calls(fn, 1)
            if once > SLOW_CALL_S:
                self.samples[name] += [first, once]
            else:
                self.calls[name] = max(1, round(BATCH_S / min(once, _time_calls(fn, 1))))

    def run(self, budget_s: float) -> None:
        take_turns({name: functools.partial(self._batch, name) for name in self.calls}, budget_s)

    def _batch(self, name: str) -> float:
        elapsed = _time_calls(self.paths[name], self.calls[name])
        self.samples[name].append(elapsed / self.calls[name])
        return elapsed

    def timings(self) -> dict[str, Timing]:
        return {name: Timing(min(v), statistics.median(v), len(v)) for name, v in self.samples.items()}


class PassSampler:
    """Per-pass samples of ``(decode, reset)`` paths over a stream's ``messages``, one pass per turn.

    A pass decodes the messages in order from a ``reset()`` (:func:`timed_pass`)
    and times each message on its own.  Why: a pass takes milliseconds (the
    numpy fallback tens) and is often preempted on a loaded machine; one
    message rarely is.  The best pass is the sum over the messages of each
    one's minimum over the passes, the median pass the sum of their medians.
    """

    def __init__(self, paths: dict[str, tuple[Callable[[bytes], object], Callable[[], None]]], messages: list[bytes]):
        self.paths, self.messages = paths, messages
        self.rows: dict[str, list[list[float]]] = {name: [] for name in paths}

    def run(self, budget_s: float) -> None:
        take_turns({name: functools.partial(self._pass, name) for name in self.paths}, budget_s, PASS_MIN_ROUNDS)

    def _pass(self, name: str) -> float:
        row = timed_pass(*self.paths[name], self.messages)[1]
        self.rows[name].append(row)
        return sum(row)

    def timings(self) -> dict[str, Timing]:
        timings = {}
        for name, passes in self.rows.items():
            per_message = np.asarray(passes)
            best, median = per_message.min(axis=0).sum(), np.median(per_message, axis=0).sum()
            timings[name] = Timing(float(best), float(median), len(passes))
        return timings


def spread(samplers: list[CallSampler] | list[PassSampler], budget_s: float, turns: int) -> None:
    """Give every sampler ``budget_s`` in ``turns`` slices, one slice each in turn.

    Why: the load of a shared machine changes over seconds; spreading each
    line over the whole run lets every line meet the same quiet and busy spells.
    """
    for _ in range(turns):
        for sampler in samplers:
            sampler.run(budget_s / turns)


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


def _sweep(quick: bool, budget_s: float, turns: int) -> list[Result]:
    """Compiled vs numpy vs rclpy per message type and message size, interleaved (see the module docstring)."""
    base_name, baselines = ros_baselines()
    lines = []
    for n in QUICK_SWEEP if quick else SWEEP:
        batch = davis_window(n, seed=n)
        for kind in TYPES:
            events = batch if kind != "evt3" else EventBatch(*_on_sensor_clock(batch), WIDTH, HEIGHT, batch.frame_id)
            raw = encode(kind, events)
            paths = {path: functools.partial(_decoder(kind, path == "compiled").decode, raw) for path in PATHS}
            paths["rclpy"] = functools.partial(baselines[kind], raw)
            lines.append((n, kind, len(raw), CallSampler(paths)))
    log.info("ingest: sweep ready (%d lines; rclpy baseline: %s)", len(lines), base_name)
    spread([sampler for *_, sampler in lines], budget_s, turns)
    results = []
    for n, kind, size, sampler in lines:
        times = sampler.timings()
        ours, numpy_rate = _rate(n, times["compiled"].best), _rate(n, times["numpy"].best)
        extra = {**_per_message(times, 1), "rclpy_Mev_s": _rate(n, times["rclpy"].best), "bytes_per_event": size / n}
        if kind == "dvs_msgs" and n == 100_000:
            extra["target"] = ">= 200 Mev/s and >= 800x rclpy"
        elif n == 10_000:
            extra["target"] = ">= 100 Mev/s"
        elif n == 10:
            extra["target"] = "<= 5 us per message"
        name = f"decode {kind} {_label(n)}"
        results.append(Result(SECTION, name, ours, "Mev/s", numpy_rate, "numpy fallback", ours / numpy_rate, extra))
    log.info("ingest: message-size sweep done")
    return results


def _per_message(times: dict[str, Timing], messages: int) -> dict[str, float | int]:
    """The per-message figures of a decode line: minimum and median µs per path, the median ratio, samples."""
    extra: dict[str, float | int] = {
        "us_per_msg": times["compiled"].best / messages * 1e6,
        "us_per_msg_median": times["compiled"].median / messages * 1e6,
        "numpy_us_per_msg": times["numpy"].best / messages * 1e6,
        "numpy_us_per_msg_median": times["numpy"].median / messages * 1e6,
    }
    if "rclpy" in times:
        extra["rclpy_us_per_msg"] = times["rclpy"].best / messages * 1e6
        extra["x_rclpy"] = times["rclpy"].best / times["compiled"].best
    extra["ratio_median"] = times["numpy"].median / times["compiled"].median
    extra["samples"] = times["compiled"].samples
    return extra


def _on_sensor_clock(batch: EventBatch) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, t, p) with times moved to a sensor clock from :data:`EVT3_CLOCK_NS`, as evt3 carries them."""
    return batch.x, batch.y, batch.t - batch.t[0] + EVT3_CLOCK_NS, batch.p


def timed_pass(
    decode: Callable[[bytes], object], reset: Callable[[], None], messages: list[bytes]
) -> tuple[list[object], list[float]]:
    """Decode ``messages`` in order after ``reset()`` (as a bag loop does): the outputs and each message's seconds."""
    clock = time.perf_counter
    out, seconds = [], []
    reset()
    for raw in messages:
        start = clock()
        out.append(decode(raw))
        seconds.append(clock() - start)
    return out, seconds


def decode_all(decoder: ma.StreamDecoder, messages: list[bytes]) -> list[EventBatch]:
    """A stream's messages decoded in order from its start: one :func:`timed_pass` of ``decoder``."""
    return timed_pass(decoder.decode, decoder.reset, messages)[0]


def _driver_streams(budget_s: float, turns: int) -> list[Result]:
    """Driver-like streams, one StreamDecoder per stream (reset between passes): compiled vs numpy vs rclpy.

    rclpy is left out for ``dvs_msgs``: a pass costs it seconds (see its sweep lines).
    """
    _, baselines = ros_baselines()
    lines = []
    for kind in TYPES:
        messages, stream = driver_stream(kind)
        paths = {}
        for path in PATHS:
            decoder = _decoder(kind, path == "compiled")  # one per stream, for every pass, as the node keeps its own
            paths[path] = decoder.decode, decoder.reset
        if kind != "dvs_msgs":
            paths["rclpy"] = baselines[kind], _nothing
        lines.append((kind, len(stream), PassSampler(paths, messages)))
    spread([sampler for *_, sampler in lines], budget_s, turns)
    results = []
    for kind, n, sampler in lines:
        times, messages = sampler.timings(), len(sampler.messages)
        ours, numpy_rate = _rate(n, times["compiled"].best), _rate(n, times["numpy"].best)
        extra = {
            "messages": messages,
            "events_per_msg": n / messages,
            **_per_message(times, messages),
            "target": ">= 50 Mev/s",
        }
        name = f"decode {kind} driver-like stream"
        results.append(Result(SECTION, name, ours, "Mev/s", numpy_rate, "numpy fallback", ours / numpy_rate, extra))
    log.info("ingest: driver-like streams done")
    return results


def _nothing() -> None:
    """The reset of a stateless path."""


def _construction(budget_s: float) -> Result:
    """The decoders' EventBatch constructor against the dataclass ``__init__``, on a 10-event message's fields."""
    b = davis_window(10)
    fields = (b.x, b.y, b.t, b.p, WIDTH, HEIGHT, b.frame_id, 0, 0)
    sampler = CallSampler(
        {"fast": functools.partial(new_event_batch, *fields), "dataclass": functools.partial(EventBatch, *fields)}
    )
    sampler.run(budget_s)
    fast, slow = (sampler.timings()[name] for name in ("fast", "dataclass"))
    extra = {"us_median": fast.median * 1e6, "dataclass_us_median": slow.median * 1e6, "samples": fast.samples}
    return Result(
        SECTION,
        "EventBatch construction",
        fast.best * 1e6,
        "us",
        slow.best * 1e6,
        "dataclass __init__",
        slow.best / fast.best,
        extra,
    )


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


def _standstill_activity(quick: bool, repeat: int) -> list[Result]:
    results = []
    for n in [10_000, 100_000] if quick else [10_000, 100_000, 1_000_000]:
        batch = davis_window(n)
        window = Window(0, int(batch.t[0]), int(batch.t[0]) + WINDOW_NS, batch)
        args = (batch.x, batch.y, batch.t, batch.p, BINS, WIDTH, HEIGHT)
        ours_ms = best_of(lambda window=window: window_activity(window, WIDTH, HEIGHT), repeat) * 1e3
        grid_ms = best_of(lambda args=args: events_to_voxel_grid(*args), repeat) * 1e3
        results.append(
            Result(SECTION, f"standstill activity {_label(n)}", ours_ms, "ms", grid_ms, "voxel grid", ours_ms / grid_ms)
        )
    log.info("ingest: standstill activity done")
    return results


def street_depth(height_m: float = 1.6, focal_px: float = 223.0, seed: int = 0) -> np.ndarray:
    """(HEIGHT, WIDTH) metres: a flat road seen from ``height_m`` below a facade at 15-40 m, with 10 % noise."""
    rng = np.random.default_rng(seed)
    den = (np.arange(HEIGHT) + 0.5 - HEIGHT / 2) / focal_px
    with np.errstate(divide="ignore"):
        road = np.where(den > 0, height_m / np.maximum(den, 1e-9), np.inf)
    facade = rng.uniform(15.0, 40.0, WIDTH)
    depth = np.minimum(road[:, None], facade[None, :]) * rng.uniform(0.9, 1.1, (HEIGHT, WIDTH))
    return np.minimum(depth, 80.0).astype(np.float32)


def _ground_stage(repeat: int, focal_px: float = 223.0) -> list[Result]:
    enc = DepthEncoding()
    depth = street_depth(focal_px=focal_px)
    log_depth = enc.to_log(depth).astype(np.float32)
    batch = davis_window(100_000)
    grid_ms = best_of(lambda: events_to_voxel_grid(batch.x, batch.y, batch.t, batch.p, BINS, WIDTH, HEIGHT), repeat)
    results = []
    for columns in (True, False):
        stage = GroundScale(GroundScaleConfig(camera_height_m=1.5, monotone_columns=columns))

        def step(stage: GroundScale = stage) -> None:
            stage.update(depth, focal_px)
            stage.apply(log_depth, depth, enc, focal_px)

        ms = best_of(step, repeat) * 1e3
        name = f"ground scale {WIDTH}x{HEIGHT}" + ("" if columns else " without the column rule")
        results.append(Result(SECTION, name, ms, "ms", grid_ms * 1e3, "voxel grid 100k", ms / (grid_ms * 1e3)))
    log.info("ingest: ground scale done")
    return results


def run(quick: bool) -> list[Result]:
    """Decode sweep, driver-like streams, voxel grids, standstill activity, ground scale; see the module docstring."""
    spent = ma.warmup()
    log.info(
        "ingest: %s; numba %s (scans ready in %.2f s)",
        _cpu(),
        "on" if backend.enabled() else "off",
        sum(spent.values()),
    )
    budget, turns = (QUICK_LINE_BUDGET_S if quick else LINE_BUDGET_S), TURNS[quick]
    return [
        *_sweep(quick, budget, turns),
        *_driver_streams(2 * budget, turns),
        _construction(budget / 2),
        *_voxel_grids(quick, 3 if quick else 5),
        *_standstill_activity(quick, 3 if quick else 5),
        *_ground_stage(3 if quick else 5),
    ]

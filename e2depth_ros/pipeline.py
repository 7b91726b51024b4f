"""``DepthPipeline``: decoder -> windower -> voxel builder -> estimator, shared by the node and replay.

It is split in the two halves a real-time driver needs:

- :meth:`DepthPipeline.ingest` (cheap, in the ROS callback): decode one raw
  message, cut it into fixed event-time windows;
- :meth:`DepthPipeline.infer` (expensive, on the inference thread): voxelize one
  window and step the recurrent network; returns a :class:`DepthFrame` stamped
  with the window's end (event time, ns).

Between windowing and voxelisation sits the camera stage (:mod:`e2depth_ros.camera`):
with the input focal length known and a model that records its training camera,
events go into the canonical camera's grid and the depth comes back at the
sensor's size (:meth:`set_input_focal`; ``CameraSetup.mode`` ``off`` disables it).

An optional :class:`~e2depth_ros.standstill_hold.StandstillHold` stage, built from ``hold``
settings, skips the network on windows in which the camera stands still and repeats the last depth.
An optional :class:`~e2depth_ros.ground_scale.GroundScale` stage, built from ``ground``
settings (the camera's mounting height), rescales every depth image to the flat ground's
geometry and bounds it by the street's (nothing below the horizon beyond the road, depth not
falling up a column); it needs the input focal length, and takes the horizon row from the
camera's cy where one is set (:meth:`set_principal_row`).  Its mounting may arrive or change
while the stream runs (:meth:`set_ground`, from the robot's transforms).

Call-order contract: ``ingest`` (and ``ingest_batch``, ``flush``, ``request_reset``,
``drop``) from one thread; ``infer`` from one (possibly other) thread, on windows
in the order ``ingest`` returned them; a window that will never be inferred must
be passed to :meth:`drop`, so that a state reset it carried is not lost.

The recurrent state is reset before the first inferred window after a stream
discontinuity: an event-time jump (backwards, or a gap above ``max_gap_ns``) or a
change of sensor size (both detected by the windower, which marks the window), or
:meth:`request_reset`.  Every reset is counted by reason.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Protocol

import numpy as np

from e2depth_ros.camera import CameraSetup, CanonicalCamera, voxel_builder
from e2depth_ros.errors import ConfigError, DecodeError
from e2depth_ros.events.pixel_counts import pixel_event_counts
from e2depth_ros.events.voxel_grid import VoxelGridBuilder
from e2depth_ros.events.windowing import DEFAULT_MAX_GAP_NS, FixedDurationWindower
from e2depth_ros.ground_scale import GroundScale, GroundScaleConfig
from e2depth_ros.standstill_hold import HoldConfig, StandstillHold, structured_activity
from e2depth_ros.types import DepthFrame, EventBatch, Window
from msg_adapters import StreamDecoder

if TYPE_CHECKING:
    from e2depth_ros.model import DepthEstimator

__all__ = ["DepthPipeline", "PipelineCounters", "Windower"]

log = logging.getLogger(__name__)

#: reset reasons, the keys of ``PipelineCounters.resets_by_reason``
RESET_TIME_BACKWARDS = "time_backwards"
RESET_TIME_GAP = "time_gap"
RESET_SENSOR_SIZE = "sensor_size"
RESET_REQUESTED = "requested"
RESET_CAMERA = "camera"

#: (reason key, human-readable detail for the log line)
Reason = tuple[str, str]


class Windower(Protocol):
    """The event-time cutter a pipeline drives (fixed windows, or one per ground-truth frame)."""

    def push(self, batch: EventBatch) -> list[Window]: ...

    def flush(self) -> list[Window]: ...

    def reset(self) -> None: ...


@dataclass(slots=True)
class PipelineCounters:
    """Totals since construction.

    ``windows == windows_inferred + windows_dropped + (windows not yet inferred)``;
    ``windows_held`` of the inferred ones repeated the last depth (standstill hold).
    ``ground_skipped`` stepped windows left out of the ground scale (too few valid ground-band
    pixels, or no input focal length); ``ground_scale`` the factor it last applied (1 when off).
    ``dropped_events`` adds the decoder's out-of-geometry events and the voxel
    builder's (events outside a configured ``width``/``height``); ``seq_gaps``
    counts EventPackets whose ``seq`` did not follow the previous one (lost messages).
    """

    messages: int = 0
    decode_errors: int = 0
    events: int = 0
    dropped_events: int = 0
    windows: int = 0
    windows_inferred: int = 0
    windows_dropped: int = 0
    windows_held: int = 0
    ground_skipped: int = 0
    ground_scale: float = 1.0
    state_resets: int = 0
    resets_by_reason: dict[str, int] = field(default_factory=dict)
    seq_gaps: int = 0
    last_decode_error: str = ""

    def snapshot(self) -> PipelineCounters:
        return replace(self, resets_by_reason=dict(self.resets_by_reason))


@dataclass(slots=True)
class _Pending:
    """Book-keeping for a window between ingest and infer/drop."""

    seq: int
    reset_reason: Reason | None


class DepthPipeline:
    """Decode -> window -> voxelize -> network, with counters (see module docstring).

    Args:
        estimator: the stateful network wrapper (``reset()``, ``step(voxel (B,H,W))``).
        events_type: ROS type name of the raw messages (``msg_adapters.DVS_EVENT_ARRAY``
            or ``EVENT_PACKET``); None when only :meth:`ingest_batch` is used.
        window_ns: window duration in event time (ns); 50 ms as in the paper.
        max_gap_ns: an event-time gap above this restarts the windows and resets the state.
        num_bins: voxel-grid bins; must equal the estimator's.
        width, height: voxel-grid size in pixels; 0 = the sensor size from the messages.
        event_mask: add ``extras["event_mask"]`` ((H, W) bool, pixels that saw an event).
        windower: what cuts the event stream (``push(batch)``, ``flush()``, ``reset()``
            returning :class:`Window` lists); default a :class:`FixedDurationWindower`
            of ``window_ns`` / ``max_gap_ns`` as in the node.  Replay passes
            :class:`~e2depth_ros.evaluation.frame_windows.FrameWindows` to get one window
            per ground-truth frame through the very same pipeline.
        camera: canonical-camera settings; default ``auto`` with the estimator's training
            camera and no input focal length yet (so no transform until one is set).
        hold: settings of the standstill hold stage; None (default) steps the network on every window.
        ground: settings of the ground scale stage; None (default) publishes the network's scale.
    """

    def __init__(
        self,
        estimator: DepthEstimator,
        *,
        events_type: str | None = None,
        window_ns: int = 50_000_000,
        max_gap_ns: int = DEFAULT_MAX_GAP_NS,
        num_bins: int = 5,
        width: int = 0,
        height: int = 0,
        event_mask: bool = False,
        windower: Windower | None = None,
        camera: CameraSetup | None = None,
        hold: HoldConfig | None = None,
        ground: GroundScaleConfig | None = None,
    ) -> None:
        est_bins = getattr(estimator, "num_bins", num_bins)
        if est_bins != num_bins:
            msg = f"num_bins = {num_bins} does not match the checkpoint's {est_bins} input bins"
            raise ConfigError(msg)
        if (width == 0) != (height == 0) or width < 0 or height < 0:
            msg = f"width = {width} and height = {height}: give both as positive pixels, or both 0"
            raise ConfigError(msg)
        self._estimator = estimator
        self._num_bins = num_bins
        self._size = (width, height)
        self._event_mask = event_mask
        self._decoder = None
        if events_type is not None:
            self._decoder = StreamDecoder(events_type)
        self._windower = windower or FixedDurationWindower(window_ns=window_ns, max_gap_ns=max_gap_ns)
        self._lock = threading.Lock()
        self._counters = PipelineCounters()
        self._pending: dict[int, _Pending] = {}
        self._seq = 0
        self._sensor_size: tuple[int, int] | None = None
        self._last_end_ns: int | None = None
        self._mark_next: Reason | None = None
        self._size_change: Reason | None = None
        self._carried: list[tuple[int, Reason]] = []  # resets of dropped windows, by window sequence
        self._builder: VoxelGridBuilder | None = None
        self._grid_key: tuple | None = None
        self._camera_setup = camera or CameraSetup(model=getattr(estimator, "camera", None))
        self._camera: CanonicalCamera | None = None
        self._stepped = False
        self._hold = StandstillHold(hold) if hold is not None else None
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # (log depth, metres) of the last step
        self._ground: GroundScale | None = None
        self._switch_ground(ground)
        self._ground_next: tuple[GroundScaleConfig | None] | None = None  # set_ground's, for the next window
        self._ground_warned = False
        self._principal_row: tuple[float, int] | None = None  # (cy px, calibrated image height; 0 unknown)
        self._row_warned = False

    # ---- ingest side ---------------------------------------------------------------------

    def ingest(self, raw: bytes) -> list[Window]:
        """Decode one serialized message (CDR bytes) and return the windows it closed.

        Raises:
            DecodeError: the message is malformed; it is counted in ``decode_errors``
                and the stream state is kept, so the caller may just log and go on.
        """
        if self._decoder is None:
            msg = "this pipeline was built without events_type: use ingest_batch()"
            raise ConfigError(msg)
        try:
            batch = self._decoder.decode(raw)
        except DecodeError as err:
            with self._lock:
                self._counters.messages += 1
                self._counters.decode_errors += 1
                self._counters.last_decode_error = str(err)
            raise
        with self._lock:
            self._counters.messages += 1
        return self.ingest_batch(batch)

    def ingest_batch(self, batch: EventBatch) -> list[Window]:
        """Window an already decoded batch (replay, simulation); returns the closed windows."""
        size = (batch.width, batch.height)
        if self._size == (0, 0) and (batch.width <= 0 or batch.height <= 0):
            with self._lock:
                self._counters.decode_errors += 1
                self._counters.last_decode_error = f"message without sensor geometry {size}"
            msg = f"message has no sensor geometry (width, height) = {size}; set the width and height parameters"
            raise DecodeError(msg)
        with self._lock:
            self._counters.events += len(batch)
            self._counters.dropped_events += batch.dropped
            if self._sensor_size is not None and size != self._sensor_size and len(batch):
                # the windower closes the pending window and marks the next one as a discontinuity
                log.info("sensor size changed from %s to %s", self._sensor_size, size)
                self._size_change = (RESET_SENSOR_SIZE, f"sensor size {self._sensor_size} -> {size}")
            if len(batch):
                self._sensor_size = size
        return self._track(self._windower.push(batch))

    def flush(self) -> list[Window]:
        """Close the partial window at the end of a finite stream (replay)."""
        return self._track(self._windower.flush())

    def request_reset(self, detail: str = "reset requested") -> None:
        """Drop the partial window and decoder state; the next window resets the network state."""
        with self._lock:
            self._restart_stream((RESET_REQUESTED, detail))

    def drop(self, window: Window) -> None:
        """Declare that ``window`` will not be inferred (backlog policy); a reset it carried moves on."""
        with self._lock:
            pending = self._pending.pop(id(window), None)
            self._counters.windows_dropped += 1
            if pending is not None and pending.reset_reason is not None:
                self._carried.append((pending.seq, pending.reset_reason))

    def set_input_focal(self, focal_px: float | None, source: str) -> None:
        """The events' focal length in px (from a parameter, a CameraInfo, ...); applies from the next window.

        A change of the resulting transform resets the recurrent state (reason ``camera``).
        """
        with self._lock:
            self._camera_setup = self._camera_setup.with_input(focal_px, source)

    def set_ground(self, ground: GroundScaleConfig | None) -> None:
        """New ground scale settings (None: off) from the next inferred window on: a fresh scale, unless they
        equal the ones in use, which keep their history."""
        with self._lock:
            self._ground_next = (ground,)

    def set_principal_row(self, cy: float | None, image_height: int = 0) -> None:
        """The events' camera cy in px (a CameraInfo's ``k[5]``): the ground scale's horizon row.

        None (default): the image's centre row.  ``image_height`` is the height the camera was
        calibrated at (0 = unknown); a cy calibrated for another size than the events' is not used.
        """
        with self._lock:
            self._principal_row = None if cy is None else (float(cy), int(image_height))

    def _ground_row(self, height: int) -> float | None:
        """The cy the ground scale uses for a ``height``-row image: the camera's, if it is for that size."""
        with self._lock:
            row = self._principal_row
        if row is None:
            return None
        cy, calibrated = row
        if calibrated and calibrated != height:
            if not self._row_warned:
                log.warning(
                    "ground scale: the camera's cy = %g px is for %d-row images, the depth has %d: using its centre",
                    cy,
                    calibrated,
                    height,
                )
                self._row_warned = True
            return None
        return cy

    def camera_description(self) -> dict:
        """``CameraSetup.describe`` for the last sensor size seen (diagnostics, replay JSON)."""
        with self._lock:
            setup, size = self._camera_setup, self._sensor_size or (0, 0)
        return setup.describe(*size)

    def _restart_stream(self, reason: Reason) -> None:
        """Caller holds the lock."""
        self._windower.reset()
        if self._decoder is not None:
            self._decoder.reset()
        self._mark_next = reason
        self._size_change = None
        self._last_end_ns = None

    def _track(self, windows: list[Window]) -> list[Window]:
        out = []
        with self._lock:
            for w in windows:
                reason = None
                if self._mark_next is not None:
                    reason, self._mark_next = self._mark_next, None
                    w = replace(w, discontinuity=True)
                elif w.discontinuity and self._size_change is not None:
                    reason, self._size_change = self._size_change, None
                elif w.discontinuity and self._last_end_ns is not None:
                    gap_s = (w.t_start_ns - self._last_end_ns) / 1e9
                    if gap_s < 0:
                        reason = (RESET_TIME_BACKWARDS, f"event time went back by {-gap_s:.3f} s")
                    else:
                        reason = (RESET_TIME_GAP, f"event-time gap of {gap_s:.3f} s")
                self._last_end_ns = w.t_end_ns
                self._seq += 1
                self._pending[id(w)] = _Pending(self._seq, reason)
                out.append(w)
            self._counters.windows += len(out)
        return out

    # ---- inference side ------------------------------------------------------------------

    def infer(self, window: Window) -> DepthFrame:
        """Voxelize ``window`` and step the network; stamp = ``window.t_end_ns`` (event time).

        ``extras``: ``window_index``, ``t_start_ns``, ``num_events``, ``reset`` (the reason
        key the state was reset for before this window, or None) and, if enabled, ``event_mask``.
        """
        with self._lock:
            pending = self._pending.pop(id(window), None)
            reason = pending.reset_reason if pending is not None else None
            if window.discontinuity and reason is None:
                reason = (RESET_TIME_GAP, "stream discontinuity")
            # a reset carried by a dropped window applies to the first later window that is inferred
            due = [c for c in self._carried if pending is None or c[0] < pending.seq]
            if due:
                self._carried = [c for c in self._carried if c not in due]
                reason = reason or due[-1][1]
        width = self._size[0] or window.events.width
        height = self._size[1] or window.events.height
        with self._lock:
            setup, ground_next, self._ground_next = self._camera_setup, self._ground_next, None
        if ground_next is not None:
            self._switch_ground(ground_next[0])
        key = (width, height, setup)
        if self._builder is None or self._grid_key != key:
            if self._builder is not None and reason is None:
                if self._grid_key[:2] != (width, height):
                    reason = (RESET_SENSOR_SIZE, f"voxel grid size {self._grid_key[:2]} -> {(width, height)}")
                else:
                    reason = (RESET_CAMERA, setup.status())
            self._camera = setup.for_sensor(width, height)
            self._builder = voxel_builder(self._num_bins, width, height, self._camera)
            self._grid_key = key
            log.info("%s (sensor %dx%d)", setup.status(), width, height)
        did_reset = reason is not None and self._stepped
        if did_reset:
            self._estimator.reset()
            key, detail = reason
            log.info("recurrent state reset before window %d at t=%d ns: %s", window.index, window.t_start_ns, detail)
            with self._lock:
                self._counters.state_resets += 1
                self._counters.resets_by_reason[key] = self._counters.resets_by_reason.get(key, 0) + 1
        if reason is not None:
            self._last = None
            if self._hold is not None:
                self._hold.reset()
            if self._ground is not None:
                self._ground.reset()
        duration_ns = window.t_end_ns - window.t_start_ns
        counts = None  # events per pixel, tallied once for the hold and the no-event mask
        if self._hold is not None or self._event_mask:
            counts = pixel_event_counts(window.events.x, window.events.y, width, height)
        quiet = self._hold is not None and self._hold.quiet(structured_activity(counts, duration_ns / 1e9), duration_ns)
        held = quiet and self._last is not None
        row = self._ground_row(height) if self._ground is not None else None  # once per window: it takes the lock
        grid, dropped = self._builder.build(window)  # also on a held window: its dropped events count
        if held:
            log_depth, depth_m = (a.copy() for a in self._last)
        else:
            log_depth, depth_m = self._estimator.step(grid)
            if self._camera is not None:
                log_depth = self._camera.to_sensor(log_depth)
                depth_m = self._estimator.encoding.to_metric(log_depth).astype(np.float32, copy=False)
            self._stepped = True
            if self._hold is not None:
                self._last = (log_depth, depth_m)
            if self._ground is not None:
                self._update_ground(depth_m, setup, row)
        if self._ground is not None:
            log_depth, depth_m = self._ground.apply(
                log_depth, depth_m, self._estimator.encoding, setup.input_focal_px, row
            )
        extras: dict = {
            "window_index": window.index,
            "t_start_ns": window.t_start_ns,
            "num_events": len(window.events),
            "reset": reason[0] if did_reset else None,
            "held": held,
        }
        if self._ground is not None:
            extras["ground_scale"] = self._ground.factor
        if self._event_mask:
            extras["event_mask"] = counts > 0  # pixels hit by at least one event of the window
        with self._lock:
            self._counters.windows_inferred += 1
            self._counters.windows_held += int(held)
            if self._ground is not None:
                self._counters.ground_scale = extras["ground_scale"]
            self._counters.dropped_events += int(dropped)
        return DepthFrame(
            stamp_ns=window.t_end_ns,
            log_depth=log_depth,
            depth_m=depth_m,
            frame_id=window.events.frame_id,
            extras=extras,
        )

    def _switch_ground(self, ground: GroundScaleConfig | None) -> None:
        """Inference thread: replace the ground scale stage between two windows (the same settings: keep it)."""
        if ground == (self._ground.config if self._ground is not None else None):
            return
        self._ground = GroundScale(ground) if ground is not None else None
        log.info("%s", ground.describe() if ground is not None else "ground scale: off")
        if ground is None:
            with self._lock:
                self._counters.ground_scale = 1.0

    def _update_ground(self, depth_m: np.ndarray, setup: CameraSetup, principal_row: float | None) -> None:
        """Feed one stepped depth image to the ground scale; without a focal length it cannot, and says so once."""
        focal = setup.input_focal_px
        if focal is None:
            if not self._ground_warned:
                log.warning("ground scale: no input focal length (focal_px or camera_info), the depth keeps its scale")
                self._ground_warned = True
            skipped = True
        else:
            skipped = not self._ground.update(depth_m, focal, principal_row)
        if skipped:
            with self._lock:
                self._counters.ground_skipped += 1

    def counters(self) -> PipelineCounters:
        """A consistent copy of the counters (safe from any thread)."""
        with self._lock:
            snap = self._counters.snapshot()
        if self._decoder is not None:
            snap.seq_gaps = self._decoder.seq_gaps
        return snap

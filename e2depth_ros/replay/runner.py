"""Run a bag through the node's :class:`~e2depth_ros.pipeline.DepthPipeline` and score it.

Two synchronisation modes:

* ``frames``: one window per ground-truth frame, ``(previous depth stamp, this stamp]``
  (:class:`~e2depth_ros.evaluation.frame_windows.FrameWindows`, as in training; the depth
  stamps are read in a first pass over the depth topic), given to the pipeline as its
  windower, so decoding, voxelisation, state handling and depth conversion are the
  node's.  This is the paper's evaluation protocol (a prediction exactly at each GT).
* ``fixed``: exactly what the node does, ``DepthPipeline.ingest`` (50 ms event-time
  windows) then ``infer``; each ground-truth frame is scored against the prediction
  with the nearest stamp within the tolerance (half a window by default).

Pairs are matched by stamp (:class:`TimestampMatcher`), never by index.

Both modes run the pipeline's canonical-camera stage: the input focal length is
``focal_px`` if set, else the bag's camera_info topic (MVSEC: ``/davis/left/camera_info``),
else none (no transform, one log line).  Depth is scored at the sensor's size.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from e2depth_ros.camera import CAMERA_MODES, CameraSetup
from e2depth_ros.camera_mounting import TF_STATIC_TOPIC, TfMounting
from e2depth_ros.errors import BagError, ConfigError, DecodeError
from e2depth_ros.evaluation.bag import (
    DEFAULT_CAMERA_INFO_TOPIC,
    DEFAULT_DEPTH_TOPIC,
    DEFAULT_EVENTS_TOPIC,
    DepthImage,
    EventMessage,
)
from e2depth_ros.evaluation.frame_windows import FrameWindows
from e2depth_ros.evaluation.metrics import CUTOFFS_M, MetricAccumulator
from e2depth_ros.evaluation.shard_source import SHARD_EVENTS, EventChunk, open_ground_truth
from e2depth_ros.ground_scale import GroundScaleConfig
from e2depth_ros.replay.matching import Match, TimestampMatcher
from e2depth_ros.standstill_hold import HoldConfig
from e2depth_ros.types import EventBatch

__all__ = ["SYNC_MODES", "FrameCallback", "ReplayConfig", "ReplayResult", "replay_bag", "save_predictions"]

#: called once per scored frame with the pair and the events of the window that predicted it
FrameCallback = Callable[[Match, EventBatch], None]

log = logging.getLogger(__name__)

SYNC_MODES = ("frames", "fixed")


@dataclass
class ReplayConfig:
    """What to read and how to pair predictions with ground truth.

    ``tolerance_ms`` None = 1 ms for ``frames`` (stamps coincide) and half a window for
    ``fixed``.  ``crop_ymax`` > 0 keeps only the top rows for scoring (official
    ``--crop_ymax``).  ``max_frames`` > 0 scores exactly that many frames (fewer if the bag has fewer) and stops.
    ``canonical_camera``, ``focal_px`` (0 = from ``camera_info_topic``), ``canonical_focal_px``
    (0 = the checkpoint's) and ``splat`` configure the canonical-camera stage;
    ``standstill_hold`` the :mod:`~e2depth_ros.standstill_hold` stage (default on, as in the
    node; None steps the network on every window); ``ground`` the :mod:`~e2depth_ros.ground_scale`
    stage (default off, as in the node: it needs the camera's height), or ``ground_frame`` to take
    that height and pitch from the bag's ``/tf_static`` (as the node's ``ground_frame``, with
    ``ground_monotone_columns``; not with ``ground``).  ``gt_bag``: a second bag
    with the depth topic, where the recording keeps it apart (MVSEC's ``*_gt`` next to ``*_data``).
    """

    events_topic: str = DEFAULT_EVENTS_TOPIC
    depth_topic: str = DEFAULT_DEPTH_TOPIC
    sync: str = "frames"
    window_ms: float = 50.0
    tolerance_ms: float | None = None
    max_depth: float | None = None
    crop_ymax: int = 0
    max_frames: int = 0
    keep_predictions: bool = False
    canonical_camera: str = "auto"
    focal_px: float = 0.0
    canonical_focal_px: float = 0.0
    camera_info_topic: str = DEFAULT_CAMERA_INFO_TOPIC
    splat: str = "area"
    standstill_hold: HoldConfig | None = field(default_factory=HoldConfig)
    ground: GroundScaleConfig | None = None
    ground_frame: str = ""
    ground_monotone_columns: bool = True
    gt_bag: str | None = None

    def __post_init__(self) -> None:
        if self.canonical_camera not in CAMERA_MODES:
            msg = f"canonical_camera must be one of {CAMERA_MODES}, got {self.canonical_camera!r}"
            raise ConfigError(msg)
        if self.focal_px < 0 or self.canonical_focal_px < 0:
            msg = f"focal lengths must be > 0 px (0 = unset), got {self.focal_px} and {self.canonical_focal_px}"
            raise ConfigError(msg)
        if self.sync not in SYNC_MODES:
            msg = f"sync must be one of {SYNC_MODES}, got {self.sync!r}"
            raise ConfigError(msg)
        if not self.window_ms > 0:
            msg = f"window_ms must be positive, got {self.window_ms}"
            raise ConfigError(msg)
        if self.ground_frame and self.ground is not None:
            msg = (
                f"--ground-frame {self.ground_frame} takes the camera's height and pitch from the bag's /tf_static: "
                "leave out --camera-height-m"
            )
            raise ConfigError(msg)
        if self.max_frames < 0 or self.crop_ymax < 0:
            msg = f"max_frames and crop_ymax must be >= 0 (0 = off), got {self.max_frames} and {self.crop_ymax}"
            raise ConfigError(msg)

    @property
    def tolerance_ns(self) -> int:
        if self.tolerance_ms is not None:
            return round(self.tolerance_ms * 1e6)
        return 1_000_000 if self.sync == "frames" else round(self.window_ms * 1e6 / 2)


@dataclass
class ReplayResult:
    """Scores and book-keeping of one replay (``as_dict`` is the JSON written by the CLI)."""

    bag: str
    sync: str
    events_type: str
    gt_bag: str | None = None
    topics: dict = field(default_factory=dict)
    messages: int = 0
    events: int = 0
    gt_frames: int = 0
    predictions: int = 0
    frames_scored: int = 0
    unmatched_gt: int = 0
    unmatched_predictions: int = 0
    decode_errors: int = 0
    max_abs_offset_ms: float = 0.0
    wall_s: float = 0.0
    metrics: dict = field(default_factory=dict)
    pipeline: dict = field(default_factory=dict)
    camera: dict = field(default_factory=dict)
    standstill_hold: dict | None = None
    ground_scale: dict | None = None
    predictions_kept: list[Match] = field(default_factory=list, repr=False)

    def as_dict(self) -> dict:
        out = asdict(self)
        out.pop("predictions_kept")
        return out


class _WindowEvents:
    """Events of predicted windows by prediction stamp, until their frame is scored (or too old to be)."""

    def __init__(self, retain_ns: int) -> None:
        self.retain_ns = retain_ns
        self._by_stamp: dict[int, EventBatch] = {}

    def add(self, stamp_ns: int, events: EventBatch) -> None:
        self._by_stamp[int(stamp_ns)] = events
        horizon = int(stamp_ns) - self.retain_ns
        for old in [s for s in self._by_stamp if s < horizon]:
            del self._by_stamp[old]

    def get(self, stamp_ns: int) -> EventBatch | None:
        return self._by_stamp.get(int(stamp_ns))


class _Scorer:
    """Both metric flavours over matched pairs, plus offset statistics; ``limit`` > 0 caps the pairs scored.

    ``on_frame`` gets every scored pair with its window's events (``window_events``).
    """

    def __init__(
        self,
        max_depth: float,
        crop_ymax: int,
        keep: bool,
        limit: int = 0,
        on_frame: FrameCallback | None = None,
        window_events: _WindowEvents | None = None,
    ) -> None:
        self.on_frame, self.window_events = on_frame, window_events
        self.accs = {f: MetricAccumulator(f, max_depth=max_depth, cutoffs=CUTOFFS_M) for f in ("official", "metric")}
        self.crop_ymax = crop_ymax
        self.keep = keep
        self.kept: list[Match] = []
        self.count = 0
        self.max_offset_ns = 0
        self.limit = limit

    @property
    def full(self) -> bool:
        return 0 < self.limit <= self.count

    def add(self, matches: list[Match]) -> None:
        for m in matches:
            if self.full:  # one message can complete several windows: never score past the limit
                return
            if m.pred_m.shape != m.gt_m.shape:
                msg = f"prediction {m.pred_m.shape} and ground truth {m.gt_m.shape} differ in size at t={m.gt_stamp_ns}"
                raise ConfigError(msg)
            rows = slice(0, self.crop_ymax) if self.crop_ymax > 0 else slice(None)
            for acc in self.accs.values():
                acc.add(m.pred_m[rows], m.gt_m[rows])
            self.count += 1
            self.max_offset_ns = max(self.max_offset_ns, abs(m.offset_ns))
            if self.keep:
                self.kept.append(m)
            if self.on_frame is not None:
                self.on_frame(m, self.window_events.get(m.pred_stamp_ns))


def replay_bag(
    path: str | Path, estimator: object, config: ReplayConfig | None = None, on_frame: FrameCallback | None = None
) -> ReplayResult:
    """Replay ``path`` through a fresh pipeline around ``estimator`` and score it.

    ``estimator`` is a :class:`~e2depth_ros.model.DepthEstimator` (reset here first);
    ``on_frame`` (pictures) is called for every scored frame, in scoring order.
    Raises :class:`~e2depth_ros.errors.BagError` for unreadable bags or missing topics.
    """
    from e2depth_ros.pipeline import DepthPipeline

    cfg = config or ReplayConfig()
    t0 = time.perf_counter()
    estimator.reset()
    max_depth = cfg.max_depth if cfg.max_depth is not None else estimator.encoding.max_depth
    matcher = TimestampMatcher(cfg.tolerance_ns)
    window_events = _WindowEvents(matcher.retain_ns) if on_frame is not None else None
    scorer = _Scorer(max_depth, cfg.crop_ymax, cfg.keep_predictions, cfg.max_frames, on_frame, window_events)
    window_ns = round(cfg.window_ms * 1e6)
    source = open_ground_truth(path, events_topic=cfg.events_topic, depth_topic=cfg.depth_topic, gt_path=cfg.gt_bag)
    with source as bag:
        gt_path = getattr(bag, "gt_path", None)  # a shard has neither a second bag nor topics
        topics = {"events": getattr(bag, "events_topic", None), "depth": getattr(bag, "depth_topic", None)}  # as read
        result = ReplayResult(
            str(path), cfg.sync, bag.events_type or SHARD_EVENTS, str(gt_path) if gt_path else None, topics
        )
        frame_sync = cfg.sync == "frames"
        camera = CameraSetup.resolve(
            mode=cfg.canonical_camera,
            model=getattr(estimator, "camera", None),
            canonical_focal_px=cfg.canonical_focal_px,
            focal_px=cfg.focal_px,
            focal_source="--focal-px",
            camera_focal_px=bag.camera_focal_px(cfg.camera_info_topic) if not cfg.focal_px else None,
            camera_source=bag.focal_source(cfg.camera_info_topic),
            splat=cfg.splat,
        )
        pipeline = DepthPipeline(
            estimator,
            events_type=bag.events_type,
            window_ns=window_ns,
            num_bins=estimator.num_bins,
            windower=FrameWindows(bag.depth_stamps()) if frame_sync else None,
            camera=camera,
            hold=cfg.standstill_hold,
            ground=cfg.ground,
        )
        mounting = _bag_mounting(bag, path, cfg) if cfg.ground_frame else None
        ground_on = cfg.ground is not None or mounting is not None
        principal = bag.camera_principal_row(cfg.camera_info_topic) if ground_on else None
        if principal is not None:
            pipeline.set_principal_row(*principal)

        def windows_of(item: EventMessage | EventChunk) -> list:
            if isinstance(item, EventChunk):
                return pipeline.ingest_batch(item.batch)
            try:
                return pipeline.ingest(item.raw)
            except DecodeError as err:
                log.warning("skipping a malformed event message: %s", err)
                return []

        mounted = False

        def infer(windows: list) -> None:
            nonlocal mounted
            for window in windows:
                if mounting is not None and (mounting.camera_frame_seen(window.events.frame_id) or not mounted):
                    _use_mounting(pipeline, mounting, path)
                    mounted = True
                frame = pipeline.infer(window)
                result.predictions += 1
                result.events += len(window.events)
                stamp = FrameWindows.frame_stamp(window) if frame_sync else frame.stamp_ns
                if window_events is not None:
                    window_events.add(stamp, window.events)
                scorer.add(matcher.add_prediction(stamp, frame.depth_m))

        for item in bag.stream():
            if scorer.full:
                break
            if isinstance(item, DepthImage):
                result.gt_frames += 1
                scorer.add(matcher.add_ground_truth(item.stamp_ns, item.depth_m))
            else:
                infer(windows_of(item))
        else:
            infer(pipeline.flush())
    scorer.add(matcher.finish())

    result.frames_scored = scorer.count
    result.unmatched_gt = matcher.unmatched_gt
    result.unmatched_predictions = matcher.unmatched_predictions
    result.max_abs_offset_ms = scorer.max_offset_ns / 1e6
    result.metrics = {f: acc.result() for f, acc in scorer.accs.items()}
    counters = pipeline.counters()
    result.pipeline = {k: v for k, v in asdict(counters).items() if isinstance(v, int | dict)}
    result.messages = counters.messages
    result.decode_errors = counters.decode_errors
    result.predictions_kept = scorer.kept
    result.camera = pipeline.camera_description()
    result.standstill_hold = asdict(cfg.standstill_hold) if cfg.standstill_hold is not None else None
    ground = mounting.config if mounting is not None else cfg.ground
    if ground is not None:  # with the horizon row the camera gave (None: the image's centre row)
        result.ground_scale = asdict(ground) | {"camera_principal_row": principal[0] if principal else None}
        if mounting is not None:
            result.ground_scale["mounting"] = mounting.describe()
    result.wall_s = time.perf_counter() - t0
    log.info(
        "replayed %s: %d predictions, %d/%d ground-truth frames scored in %.1f s",
        path,
        result.predictions,
        result.frames_scored,
        result.gt_frames,
        result.wall_s,
    )
    return result


def _bag_mounting(bag, path: str | Path, cfg: ReplayConfig) -> TfMounting:
    """The bag's ``/tf_static``, read up front (latched joints are recorded once, at the start)."""
    mounting = TfMounting(cfg.ground_frame, monotone_columns=cfg.ground_monotone_columns)
    messages = bag.static_transforms()
    if not messages:
        msg = f"--ground-frame {cfg.ground_frame}: {str(path)!r} has no {TF_STATIC_TOPIC} messages"
        raise BagError(msg)
    for message in messages:
        for reason in mounting.add_message(message)[1]:
            log.warning("%s: ignoring a transform: %s", TF_STATIC_TOPIC, reason)
    return mounting


def _use_mounting(pipeline, mounting: TfMounting, path: str | Path) -> None:
    """The events' frame is known: the mounting it has in the bag, or a BagError saying why there is none."""
    if mounting.config is None:
        msg = f"--ground-frame {mounting.ground_frame}: {str(path)!r}: {mounting.reason}"
        raise BagError(msg)
    log.info("%s", mounting.status_line())
    pipeline.set_ground(mounting.config)


def save_predictions(result: ReplayResult, path: str | Path) -> Path:
    """Matched pairs to ``.npz``: ``gt_stamps_ns``, ``pred_stamps_ns``, ``pred_m``, ``gt_m`` (N, H, W)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    kept = result.predictions_kept
    np.savez_compressed(
        path,
        gt_stamps_ns=np.asarray([m.gt_stamp_ns for m in kept], np.int64),
        pred_stamps_ns=np.asarray([m.pred_stamp_ns for m in kept], np.int64),
        pred_m=np.stack([m.pred_m for m in kept]) if kept else np.zeros((0, 0, 0), np.float32),
        gt_m=np.stack([m.gt_m for m in kept]) if kept else np.zeros((0, 0, 0), np.float32),
    )
    return path

"""One simulated sequence: plan render times, render (in parallel), run the event model.

Rendering is a pure function of (scene, trajectory, time) and runs in worker
processes; the event model is the only consumer of randomness after set-up and
runs in order in the calling process, so the output is identical for any number
of workers.
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from e2depth_ros.errors import ConfigError
from e2depth_ros.sim.esim import EventModelConfig, EventSimulator, log_intensity
from e2depth_ros.sim.render import MAX_DEPTH_M, SKY, Renderer
from e2depth_ros.sim.scene import (
    LAYOUTS,
    Camera,
    Scene,
    SceneConfig,
    Trajectory,
    check_variety,
    clear_path,
    make_scene,
    make_trajectory,
    right_turn,
)
from e2depth_ros.types import EventBatch

__all__ = [
    "DEFAULT_CONTRAST_RANGE",
    "EPOCH_NS",
    "SequenceSpec",
    "SimulatedSequence",
    "build_world",
    "image_motion",
    "simulate_sequence",
]

log = logging.getLogger(__name__)

#: event time of t = 0 of sequence 0: an absolute ROS-like epoch (1.5e9 s), as in MVSEC
EPOCH_NS = 1_500_000_000 * 10**9
#: spacing of the time bases of consecutive sequences
SEQUENCE_SPACING_NS = 3600 * 10**9
DAVIS_WIDTH = 346
#: the range of the per-sequence draw of C+ (log units) when no contrast is fixed
DEFAULT_CONTRAST_RANGE = (0.15, 0.45)


@dataclass(frozen=True, slots=True)
class SequenceSpec:
    """Everything that determines one sequence (with ``seed`` and ``index``, the output is fixed).

    ``focal_px`` None draws f ~ U(190, 230) px scaled to ``width`` / 346; ``contrast`` None
    draws C+ ~ U(``contrast_range``), by default U(0.15, 0.45), and C- = C+ * U(0.8, 1.25) per
    sequence.  ``variety`` 1 adds the
    wider draws (heading wiggle up to 9 deg, camera pitch -4..4 deg, hot pixels, per-pixel
    refractory spread, threshold drift); 2 adds to those a wider world: cross streets, highways
    (15-30 m/s, no stops), a right turn at an intersection in reach in 70 % of the sequences,
    and in town crawling and stops of up to 6 s.  Each level draws the lower levels' sequences
    exactly as before it existed.
    """

    index: int
    seed: int
    seconds: float
    width: int = DAVIS_WIDTH
    height: int = 260
    focal_px: float | None = None
    depth_rate_hz: float = 20.0
    speed_range: tuple[float, float] = (3.0, 15.0)
    stops: bool = True
    rotations: bool = True
    scene: SceneConfig = field(default_factory=SceneConfig)
    contrast: tuple[float, float] | None = None
    contrast_range: tuple[float, float] = DEFAULT_CONTRAST_RANGE
    sigma: float = 0.03
    noise: bool = True
    max_px_per_step: float = 2.0
    motion_percentile: float = 95.0
    min_substeps: int = 20
    max_substeps: int = 60
    supersample: int = 1
    variety: int = 0

    def __post_init__(self) -> None:
        if not self.seconds > 0:
            raise ConfigError(f"seconds must be > 0, got {self.seconds}")
        if not 1.0 <= self.depth_rate_hz <= 100.0:
            raise ConfigError(f"depth rate must be within [1, 100] Hz, got {self.depth_rate_hz}")
        if self.width < 8 or self.height < 8:
            raise ConfigError(f"image size must be at least 8x8, got {self.width}x{self.height}")
        if not 1 <= self.min_substeps <= self.max_substeps:
            raise ConfigError(f"need 1 <= min_substeps <= max_substeps, got {self.min_substeps}, {self.max_substeps}")
        if self.max_px_per_step <= 0:
            raise ConfigError(f"max_px_per_step must be > 0, got {self.max_px_per_step}")
        if not 50.0 <= self.motion_percentile <= 100.0:
            raise ConfigError(f"motion_percentile must be within [50, 100], got {self.motion_percentile}")
        if self.supersample not in (1, 2, 3, 4):
            raise ConfigError(f"supersample must be 1..4, got {self.supersample}")
        lo, hi = self.contrast_range
        if not 0.0 < lo <= hi:
            raise ConfigError(f"contrast_range must satisfy 0 < low <= high, got {self.contrast_range}")
        check_variety(self.variety)


@dataclass(frozen=True, slots=True)
class SimulatedSequence:
    """Events (absolute ns), depth frames (F, H, W) float32 m (NaN sky), their stamps (F,) ns, metadata."""

    events: EventBatch
    depth_m: np.ndarray
    stamps_ns: np.ndarray
    meta: dict


# --- worker side -----------------------------------------------------------------------------

_WORKER: dict = {}


def _init_worker(scene: Scene, camera: Camera, trajectory: Trajectory, supersample: int) -> None:
    _WORKER["renderer"] = Renderer(scene, camera, supersample)
    _WORKER["trajectory"] = trajectory


def _render_chunk(tasks: list[tuple[float, bool]]) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """Render (t_s, want_depth) tasks with the worker's renderer: (intensity, depth or None)."""
    r: Renderer = _WORKER["renderer"]
    traj: Trajectory = _WORKER["trajectory"]
    out = []
    for t_s, want_depth in tasks:
        pos, rot = traj.pose(t_s)
        out.append((r.intensity(pos, rot, t_s), r.depth(pos, rot, t_s) if want_depth else None))
    return out


# --- planning --------------------------------------------------------------------------------


def _project(cam: Camera, pts: np.ndarray, pos: np.ndarray, rot: np.ndarray, at_infinity: np.ndarray):
    c = (pts - np.where(at_infinity[:, None], 0.0, pos)) @ rot
    z = c[:, 2]
    ok = z > 0.1
    zs = np.where(ok, z, 1.0)
    return np.stack([cam.fx * c[:, 0] / zs + cam.cx, cam.fy * c[:, 1] / zs + cam.cy], 1), ok


def image_motion(
    scene: Scene, cam: Camera, traj: Trajectory, t0: float, t1: float, probe: Renderer, percentile: float = 100.0
) -> float:
    """Pixel displacement between t0 and t1 of points seen at t0 (ego and object motion): the given
    percentile over a coarse grid of rays cast by ``probe`` (100 = the largest)."""
    pos0, rot0 = traj.pose(t0)
    pos1, rot1 = traj.pose(t1)
    hits = probe.cast(pos0, rot0, t0)
    d = hits.dirs.reshape(-1, 3)
    t = hits.t.ravel().astype(np.float64)
    obj = hits.obj.ravel()
    sky = obj == SKY
    far = sky | (t > 1e4)
    pts = np.where(far[:, None], d, pos0 + np.where(far, 0.0, t)[:, None] * d)
    moved = pts.copy()
    boxes = obj >= 0
    moved[boxes] += scene.box_vel[obj[boxes]] * (t1 - t0)
    a, ok0 = _project(cam, pts, pos0, rot0, far)
    b, ok1 = _project(cam, moved, pos1, rot1, far)
    inside = ok0 & ok1 & (a[:, 0] >= 0) & (a[:, 0] < cam.width) & (a[:, 1] >= 0) & (a[:, 1] < cam.height)
    if not inside.any():
        return 0.0
    return float(np.percentile(np.linalg.norm(b[inside] - a[inside], axis=1), percentile))


def _plan(spec: SequenceSpec, scene: Scene, cam: Camera, traj: Trajectory, stamps_us: np.ndarray) -> list[np.ndarray]:
    """Render times (ns from t=0, on the 1 us event-time grid) per depth interval, adaptive so that
    the image motion of ``motion_percentile`` % of the pixels stays within ``max_px_per_step``."""
    probe = Renderer(scene, cam.scaled(max(8.0 / cam.width, min(1.0, 48.0 / cam.width))))
    stamps_s = stamps_us * 1e-6
    plan = []
    for k in range(1, len(stamps_us)):
        motion = image_motion(scene, cam, traj, stamps_s[k - 1], stamps_s[k], probe, spec.motion_percentile)
        n = int(np.clip(math.ceil(motion / spec.max_px_per_step), spec.min_substeps, spec.max_substeps))
        span = stamps_us[k] - stamps_us[k - 1]
        plan.append((stamps_us[k - 1] + (np.arange(1, n + 1) * span) // n) * 1000)
    return plan


def _draw_parameters(spec: SequenceSpec, rng: np.random.Generator, scene: Scene) -> tuple[Camera, EventModelConfig]:
    f = spec.focal_px if spec.focal_px is not None else rng.uniform(190.0, 230.0) * spec.width / DAVIS_WIDTH
    cam = Camera(spec.width, spec.height, float(f), float(f), spec.width / 2.0, spec.height / 2.0)
    if spec.contrast is not None:
        c_pos, c_neg = spec.contrast
    else:
        c_pos = rng.uniform(*spec.contrast_range)
        c_neg = c_pos * rng.uniform(0.8, 1.25)
    defects = {}
    if spec.variety and spec.noise:
        defects = {
            "hot_pixel_fraction": float(rng.uniform(0.0, 5e-4)),
            "hot_pixel_hz": float(rng.uniform(5.0, 50.0)),
            "refractory_spread": float(rng.uniform(0.0, 0.6)),
            "threshold_drift": float(rng.uniform(0.0, 0.15)),
            "drift_period_s": float(rng.uniform(2.0, 20.0)),
        }
    events = EventModelConfig(
        c_pos=float(c_pos),
        c_neg=float(c_neg),
        sigma=spec.sigma,
        refractory_ns=int(rng.uniform(0.0, 1e6)) if spec.noise else 0,
        shot_noise_hz=scene.shot_noise_hz if spec.noise else 0.0,
        leak_hz=float(rng.uniform(0.0, 0.2)) if spec.noise else 0.0,
        log_eps=float(rng.uniform(0.005, 0.02)),
        **defects,
    )
    return cam, events


def _chunks(tasks: list[tuple[float, bool]], size: int) -> Iterator[list[tuple[float, bool]]]:
    for i in range(0, len(tasks), size):
        yield tasks[i : i + size]


def build_world(spec: SequenceSpec) -> tuple[Scene, Camera, Trajectory, EventModelConfig, np.random.Generator]:
    """Scene, camera, trajectory, event-model parameters and the event model's generator of a spec."""
    scene_rng, traj_rng, param_rng, event_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence([spec.seed, spec.index]).spawn(4)
    )
    top = spec.speed_range[1]
    if spec.variety >= 2:  # a highway drawn for the sequence drives at its own speeds
        top = max(top, *(lay["speed"][1] for lay in LAYOUTS.values() if "speed" in lay))
    length = top * (spec.seconds + 1.0) + 40.0
    scene_cfg = replace(spec.scene, variety=int(spec.variety), length_m=max(spec.scene.length_m, length))
    scene = make_scene(scene_rng, scene_cfg)
    turns = {}
    if spec.variety:
        turns = {"yaw_deg": float(traj_rng.uniform(2.0, 9.0)), "pitch_bias_deg": float(traj_rng.uniform(-4.0, 4.0))}
    speed, stops = spec.speed_range, spec.stops
    if spec.variety >= 2:  # crawling in town; a highway keeps its own speeds
        layout = LAYOUTS[scene.layout]
        turns["slow"] = "speed" not in layout
        speed, stops = layout.get("speed", speed), layout.get("stops", stops)
    traj = make_trajectory(traj_rng, spec.seconds, speed, stops, scene.road_half_width, spec.rotations, **turns)
    if spec.variety >= 2:
        if traj_rng.random() < 0.7:
            traj = right_turn(traj_rng, traj, scene, spec.seconds)
        scene = clear_path(scene, traj, spec.seconds)
    cam, ev_cfg = _draw_parameters(spec, param_rng, scene)
    return scene, cam, traj, ev_cfg, event_rng


def simulate_sequence(
    spec: SequenceSpec, workers: int = 1, progress: Callable[[int, int], None] | None = None
) -> SimulatedSequence:
    """Render and simulate one sequence; ``progress(done, total)`` is called after each rendered frame."""
    scene, cam, traj, ev_cfg, event_rng = build_world(spec)
    n_frames = math.floor(spec.seconds * spec.depth_rate_hz + 1e-9) + 1
    stamps_us = np.rint(np.arange(n_frames) * 1e6 / spec.depth_rate_hz).astype(np.int64)
    plan = _plan(spec, scene, cam, traj, stamps_us)
    render_ns = np.concatenate([[0], *plan]) if plan else np.zeros(1, np.int64)
    depth_at = set((stamps_us * 1000).tolist())
    tasks = [(int(t) * 1e-9, int(t) in depth_at) for t in render_ns]
    base_ns = EPOCH_NS + spec.index * SEQUENCE_SPACING_NS
    log.info("sequence %d: %d renders for %d depth frames (%s)", spec.index, len(tasks), n_frames, scene.lighting)

    results = _render_all(scene, cam, traj, spec.supersample, tasks, workers)
    sim: EventSimulator | None = None
    xs, ys, ts, ps, depths = [], [], [], [], []
    for i, (img, depth) in enumerate(results):
        logi = log_intensity(img, ev_cfg.log_eps)
        if sim is None:
            sim = EventSimulator(ev_cfg, logi, base_ns, event_rng)
        else:
            x, y, t, p = sim.step(logi, base_ns + int(render_ns[i]))
            xs.append(x)
            ys.append(y)
            ts.append(t)
            ps.append(p)
        if depth is not None:
            depths.append(depth)
        if progress is not None:
            progress(i + 1, len(tasks))
    cat = lambda a, dt: np.concatenate(a) if a else np.empty(0, dt)  # noqa: E731
    events = EventBatch(
        cat(xs, np.uint16), cat(ys, np.uint16), cat(ts, np.int64), cat(ps, np.int8), cam.width, cam.height
    )
    meta = {
        "index": spec.index,
        "seed": spec.seed,
        "seconds": spec.seconds,
        "width": cam.width,
        "height": cam.height,
        "fx": cam.fx,
        "fy": cam.fy,
        "cx": cam.cx,
        "cy": cam.cy,
        "depth_rate_hz": spec.depth_rate_hz,
        "max_depth_m": MAX_DEPTH_M,
        "t0_ns": base_ns,
        "renders": len(tasks),
        "supersample": spec.supersample,
        "event_model": asdict(ev_cfg),
        "thresholds": {"c_pos": ev_cfg.c_pos, "c_neg": ev_cfg.c_neg, "sigma": ev_cfg.sigma},
        "refractory_ns": ev_cfg.refractory_ns,
        "lighting": scene.lighting,
        "layout": scene.layout,
        "gain": scene.gain,
        "speed_range_mps": list(spec.speed_range),
        "mean_speed_mps": float(traj.arc_length(spec.seconds) / spec.seconds),
        "camera_height_m": scene.ground_y,
        "camera_pitch_bias_deg": math.degrees(traj.pitch_bias),
        "variety": int(spec.variety),
        "cross_streets": int(scene.cross_z.size),
        "right_turn_at_m": traj.turn_s if math.isfinite(traj.turn_s) else None,
        "num_events": len(events),
    }
    return SimulatedSequence(events, np.stack(depths), base_ns + stamps_us * 1000, meta)


def _render_all(scene, cam, traj, supersample, tasks, workers) -> Iterator[tuple[np.ndarray, np.ndarray | None]]:
    """Rendered frames in task order; a spawn pool when ``workers`` > 1."""
    if workers <= 1:
        _init_worker(scene, cam, traj, supersample)
        for chunk in _chunks(tasks, 8):
            yield from _render_chunk(chunk)
        return
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_worker, initargs=(scene, cam, traj, supersample)) as pool:
        for frames in pool.imap(_render_chunk, _chunks(tasks, 8)):
            yield from frames

"""Procedural driving scenes and camera trajectories.

World frame: X right, Y *down*, Z forward along the street (so the camera's
optical frame equals the world frame at zero yaw/pitch/roll); the ground is the
plane ``Y = ground_y`` (> 0, the camera height), distances in metres, time in s.
Everything above the ground is an axis-aligned box (buildings, parked and
moving cars, poles); what no ray hits is sky at infinity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from e2depth_ros.errors import ConfigError
from e2depth_ros.sim.textures import MATERIALS, TextureBank, make_texture_bank

__all__ = [
    "LIGHTING",
    "Camera",
    "Scene",
    "SceneConfig",
    "Trajectory",
    "camera_from_hfov",
    "make_scene",
    "make_trajectory",
]

#: lighting preset -> (global gain range, shot-noise rate range in Hz/px)
LIGHTING: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "day": ((0.7, 1.0), (0.0, 0.05)),
    "dusk": ((0.15, 0.35), (0.05, 0.3)),
    "night": ((0.02, 0.08), (0.3, 1.5)),
}


@dataclass(frozen=True, slots=True)
class Camera:
    """Pinhole intrinsics in pixels (no distortion), like a rectified DAVIS346."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def scaled(self, factor: float) -> Camera:
        """The same field of view sampled ``factor`` times denser (pixel centres kept consistent)."""
        return Camera(
            round(self.width * factor),
            round(self.height * factor),
            self.fx * factor,
            self.fy * factor,
            (self.cx + 0.5) * factor - 0.5,
            (self.cy + 0.5) * factor - 0.5,
        )


def camera_from_hfov(width: int, height: int, hfov_deg: float) -> Camera:
    """Square-pixel camera with the principal point at the image centre."""
    if not 10.0 <= hfov_deg <= 170.0:
        msg = f"hfov must be within [10, 170] degrees, got {hfov_deg}"
        raise ConfigError(msg)
    f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return Camera(width, height, f, f, width / 2.0, height / 2.0)


@dataclass(frozen=True, slots=True)
class SceneConfig:
    """Knobs of the scene generator; defaults give a DENSE-like urban street."""

    length_m: float = 300.0
    buildings: bool = True
    parked_cars_per_100m: float = 6.0
    moving_cars: int = 3
    poles_per_100m: float = 5.0
    texture_size: int = 512
    lighting: str = "random"

    def __post_init__(self) -> None:
        if self.lighting not in {"random", *LIGHTING}:
            msg = f"lighting must be random|{'|'.join(LIGHTING)}, got {self.lighting!r}"
            raise ConfigError(msg)


@dataclass(frozen=True, slots=True)
class Scene:
    """Static description of one sequence's world.

    Boxes are (N, 3) corner arrays at t = 0 that move with ``box_vel`` (m/s).
    """

    box_min: np.ndarray
    box_max: np.ndarray
    box_vel: np.ndarray
    box_material: np.ndarray
    box_gain: np.ndarray
    ground_y: float
    road_half_width: float
    sun: np.ndarray
    ambient: float
    gain: float
    sky: float
    lighting: str
    shot_noise_hz: float
    textures: TextureBank = field(repr=False)

    def boxes_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Box corners (N, 3) at time ``t_s``."""
        off = self.box_vel * t_s
        return self.box_min + off, self.box_max + off


def _street_side(rng: np.random.Generator, side: int, x_front: float, length: float, ground_y: float) -> list[tuple]:
    """Buildings along one side: (min, max, material) with gaps backed by a second row."""
    out = []
    z = -30.0
    facades = [MATERIALS["facade_windows"], MATERIALS["facade_brick"], MATERIALS["facade_panels"]]
    while z < length + 80.0:
        width = rng.uniform(8.0, 35.0)
        setback = rng.uniform(0.0, 4.0)
        height = rng.uniform(6.0, 30.0)
        depth = rng.uniform(8.0, 20.0)
        near = x_front + setback
        xs = sorted((side * near, side * (near + depth)))
        out.append(((xs[0], ground_y - height, z), (xs[1], ground_y, z + width), int(rng.choice(facades))))
        z += width
        if rng.random() < 0.25:
            gap = rng.uniform(6.0, 15.0)
            back = near + depth + rng.uniform(5.0, 20.0)
            xs = sorted((side * back, side * (back + 15.0)))
            top = ground_y - rng.uniform(8.0, 35.0)
            out.append(((xs[0], top, z - 5.0), (xs[1], ground_y, z + gap + 5.0), int(rng.choice(facades))))
            z += gap
    return out


def make_scene(rng: np.random.Generator, config: SceneConfig) -> Scene:
    """Random street: road, sidewalks, buildings, parked/moving cars, poles, lighting."""
    ground_y = rng.uniform(1.2, 1.8)
    road = rng.uniform(5.25, 7.0)
    sidewalk = rng.uniform(2.0, 4.0)
    boxes: list[tuple] = []
    g = ground_y
    if config.buildings:
        for side in (-1, 1):
            boxes += _street_side(rng, side, road + sidewalk, config.length_m, ground_y)
    car = MATERIALS["car"]
    for side in (-1, 1):
        n = rng.poisson(config.parked_cars_per_100m * config.length_m / 100.0)
        for z in np.sort(rng.uniform(-10.0, config.length_m + 60.0, n)):
            cx = side * (road - 0.95)
            h = rng.uniform(1.3, 1.8)
            ln = rng.uniform(3.8, 5.0)
            boxes.append(((cx - 0.9, g - h, z), (cx + 0.9, g, z + ln), car))
        n = rng.poisson(config.poles_per_100m * config.length_m / 100.0)
        for z in np.sort(rng.uniform(-10.0, config.length_m + 60.0, n)):
            cx = side * (road + 0.5)
            r = rng.uniform(0.08, 0.2)
            boxes.append(((cx - r, g - rng.uniform(3.0, 8.0), z - r), (cx + r, g, z + r), MATERIALS["pole"]))
    vels = [(0.0, 0.0, 0.0)] * len(boxes)
    for _ in range(config.moving_cars):
        lane_x = -0.45 * road
        z0 = rng.uniform(10.0, config.length_m + 60.0)
        speed = rng.uniform(3.0, 15.0) * (1 if rng.random() < 0.5 else -1)
        h = rng.uniform(1.3, 1.8)
        boxes.append(((lane_x - 0.9, g - h, z0), (lane_x + 0.9, g, z0 + 4.5), car))
        vels.append((0.0, 0.0, speed))
    lighting = config.lighting if config.lighting != "random" else str(rng.choice(list(LIGHTING), p=[0.6, 0.2, 0.2]))
    (g_lo, g_hi), (n_lo, n_hi) = LIGHTING[lighting]
    elev = rng.uniform(0.2, 1.2)
    azim = rng.uniform(0.0, 2.0 * math.pi)
    sun = np.array([math.cos(elev) * math.sin(azim), -math.sin(elev), math.cos(elev) * math.cos(azim)])
    n = len(boxes)
    return Scene(
        box_min=np.array([b[0] for b in boxes], float).reshape(n, 3),
        box_max=np.array([b[1] for b in boxes], float).reshape(n, 3),
        box_vel=np.array(vels, float).reshape(n, 3),
        box_material=np.array([b[2] for b in boxes], np.int64),
        box_gain=rng.uniform(0.5, 1.3, n),
        ground_y=float(ground_y),
        road_half_width=float(road),
        sun=sun,
        ambient=float(rng.uniform(0.3, 0.6)),
        gain=float(rng.uniform(g_lo, g_hi)),
        sky=float(rng.uniform(0.8, 1.0) if lighting == "day" else rng.uniform(0.1, 0.5)),
        lighting=lighting,
        shot_noise_hz=float(rng.uniform(n_lo, n_hi)),
        textures=make_texture_bank(rng, config.texture_size),
    )


def _wiggle(rng: np.random.Generator, amplitude: float, wavelengths: tuple[float, float], n: int = 3):
    """Random smooth function of arc length: sum of ``n`` sinusoids; returns (amps, k, phases)."""
    amps = rng.uniform(0.3, 1.0, n)
    amps *= amplitude / amps.sum()
    k = 2.0 * math.pi / rng.uniform(*wavelengths, n)
    return amps, k, rng.uniform(0.0, 2.0 * math.pi, n)


def _eval(params, s: np.ndarray | float, derivative: bool = False):
    amps, k, ph = params
    arg = np.multiply.outer(s, k) + ph
    if derivative:
        return (amps * k * np.cos(arg)).sum(-1)
    return (amps * np.sin(arg)).sum(-1)


@dataclass(frozen=True, slots=True)
class Trajectory:
    """Ego motion: speed profile in time, lane weaving and rotations as functions of arc length.

    Rotations depend on arc length so a stopped vehicle is perfectly still.
    """

    t_grid: np.ndarray
    s_grid: np.ndarray
    lane_x: float
    lateral: tuple
    yaw: tuple
    pitch: tuple
    roll: tuple
    bounce: tuple

    def arc_length(self, t_s: float) -> float:
        return float(np.interp(t_s, self.t_grid, self.s_grid))

    def speed(self, t_s: float) -> float:
        """Ego speed (m/s), finite difference of the arc length."""
        return (self.arc_length(t_s + 1e-3) - self.arc_length(t_s - 1e-3)) / 2e-3

    def pose(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,), R (3, 3) camera->world) at time ``t_s``."""
        s = self.arc_length(t_s)
        pos = np.array([self.lane_x + _eval(self.lateral, s), -_eval(self.bounce, s), s])
        yaw = math.atan(_eval(self.lateral, s, derivative=True)) + _eval(self.yaw, s)
        pitch, roll = _eval(self.pitch, s), _eval(self.roll, s)
        cy, sy = math.cos(yaw), math.sin(yaw)
        cp, sp = math.cos(pitch), math.sin(pitch)
        cr, sr = math.cos(roll), math.sin(roll)
        r_yaw = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
        r_pitch = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
        r_roll = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
        return pos, r_yaw @ r_pitch @ r_roll


def make_trajectory(
    rng: np.random.Generator,
    seconds: float,
    speed_range: tuple[float, float] = (3.0, 15.0),
    stops: bool = True,
    road_half_width: float = 6.0,
    rotations: bool = True,
) -> Trajectory:
    """Cruise segments of random speed with smooth transitions and occasional stops."""
    lo, hi = speed_range
    if not 0.0 <= lo <= hi <= 40.0:
        msg = f"speed range must satisfy 0 <= min <= max <= 40 m/s, got {speed_range}"
        raise ConfigError(msg)
    dt = 1e-3
    t = np.arange(0.0, seconds + 1.0, dt)
    target = np.empty_like(t)
    i = 0
    while i < t.size:
        n = int(rng.uniform(1.5, 4.0) / dt)
        stop = stops and i > 0 and rng.random() < 0.3
        target[i : i + n] = 0.0 if stop else rng.uniform(lo, hi)
        i += n
    tau = 0.4
    kernel = np.exp(-np.arange(0.0, 5 * tau, dt) / tau)
    speed = np.convolve(np.concatenate([np.full(kernel.size, target[0]), target]), kernel / kernel.sum())
    speed = speed[kernel.size : kernel.size + t.size]
    s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * dt)])
    rot = 1.0 if rotations else 0.0
    return Trajectory(
        t_grid=t,
        s_grid=s,
        lane_x=0.4 * road_half_width,
        lateral=_wiggle(rng, 0.4 * rot, (40.0, 120.0)),
        yaw=_wiggle(rng, math.radians(3.0) * rot, (15.0, 60.0)),
        pitch=_wiggle(rng, math.radians(1.0) * rot, (5.0, 30.0)),
        roll=_wiggle(rng, math.radians(1.0) * rot, (8.0, 40.0)),
        bounce=_wiggle(rng, 0.03 * rot, (3.0, 12.0)),
    )

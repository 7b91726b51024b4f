"""Procedural driving scenes and camera trajectories.

World frame: X right, Y *down*, Z forward along the street (so the camera's
optical frame equals the world frame at zero yaw/pitch/roll); the ground is the
plane ``Y = ground_y`` (> 0, the camera height), distances in metres, time in s.
Everything above the ground is an axis-aligned box (buildings, parked and
moving cars, poles); what no ray hits is sky at infinity.  ``SceneConfig.variety``
2 widens the world: cross streets (intersections with cross traffic and buildings
down the side street), a highway layout, and right turns into a cross street.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from e2depth_ros.errors import ConfigError
from e2depth_ros.sim.textures import MATERIALS, TextureBank, make_texture_bank

__all__ = [
    "LAYOUTS",
    "LIGHTING",
    "VARIETY_LEVELS",
    "Camera",
    "Scene",
    "SceneConfig",
    "Trajectory",
    "camera_from_hfov",
    "check_variety",
    "clear_path",
    "make_scene",
    "make_trajectory",
    "right_turn",
]

#: lighting preset -> (global gain range, shot-noise rate range in Hz/px)
LIGHTING: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "day": ((0.7, 1.0), (0.0, 0.05)),
    "dusk": ((0.15, 0.35), (0.05, 0.3)),
    "night": ((0.02, 0.08), (0.3, 1.5)),
}

#: street layout -> (road half width, sidewalk, building setback beyond the sidewalk (m) or None for no
#: buildings near the road, parked-car density factor, parking rows beside the road, trees, pedestrians
#: per 100 m, moving cars); drawn with probabilities ``LAYOUT_P``
LAYOUTS: dict[str, dict] = {
    "street": {
        "road": (5.25, 7.0),
        "sidewalk": (2.0, 4.0),
        "setback": (0.0, 4.0),
        "parked": 1.0,
        "rows": 0,
        "trees": (0.0, 6.0),
        "people": (0.0, 8.0),
        "moving": (1, 4),
    },
    "alley": {
        "road": (3.0, 4.0),
        "sidewalk": (0.5, 1.5),
        "setback": (0.0, 1.0),
        "parked": 0.5,
        "rows": 0,
        "trees": (0.0, 1.0),
        "people": (2.0, 10.0),
        "moving": (0, 0),
    },
    "avenue": {
        "road": (8.0, 12.0),
        "sidewalk": (3.0, 6.0),
        "setback": (0.0, 8.0),
        "parked": 1.0,
        "rows": 0,
        "trees": (4.0, 12.0),
        "people": (0.0, 12.0),
        "moving": (3, 7),
    },
    "open": {
        "road": (5.25, 8.0),
        "sidewalk": (1.0, 3.0),
        "setback": None,
        "parked": 0.5,
        "rows": 4,
        "trees": (0.0, 8.0),
        "people": (0.0, 4.0),
        "moving": (0, 4),
    },
    # drawn only with variety 2; "speed" overrides the sequence's ego speed range, "stops" its stops
    "highway": {
        "road": (9.0, 14.0),
        "sidewalk": (2.0, 5.0),
        "setback": None,
        "parked": 0.0,
        "rows": 0,
        "trees": (0.0, 3.0),
        "people": (0.0, 0.0),
        "moving": (3, 10),
        "speed": (15.0, 30.0),
        "stops": False,
    },
}
#: the ego lane's offset from the road centre, as a fraction of the road half width (right-hand traffic)
TRAJECTORY_LANE = 0.4
LAYOUT_P = {"street": 0.4, "alley": 0.15, "avenue": 0.2, "open": 0.25}
#: layout draw of variety 2 (the highway joins)
LAYOUT_P_WIDE = {"street": 0.3, "alley": 0.15, "avenue": 0.2, "open": 0.2, "highway": 0.15}
#: cross streets (variety 2): layout -> (block length range (m), cross-street half width range (m)); the
#: first one is 15-50 m ahead, within reach of most sequences
CROSS_STREETS: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "street": ((30.0, 100.0), (4.0, 7.0)),
    "alley": ((25.0, 80.0), (2.5, 4.0)),
    "avenue": ((40.0, 150.0), (5.0, 9.0)),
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


#: levels of ``variety`` (SceneConfig, SequenceSpec and ``e2depth simulate --variety``)
VARIETY_LEVELS = (0, 1, 2)


def check_variety(level: int) -> None:
    """ConfigError unless ``level`` is one of :data:`VARIETY_LEVELS`."""
    if level not in VARIETY_LEVELS:
        msg = f"variety must be 0, 1 or 2, got {level!r}"
        raise ConfigError(msg)


@dataclass(frozen=True, slots=True)
class SceneConfig:
    """Knobs of the scene generator; defaults give a DENSE-like urban street."""

    length_m: float = 300.0
    buildings: bool = True
    parked_cars_per_100m: float = 6.0
    moving_cars: int = 3
    poles_per_100m: float = 5.0
    trees: bool = True
    people: bool = True
    texture_size: int = 512
    lighting: str = "random"
    layout: str = "street"
    camera_height_m: tuple[float, float] = (1.2, 1.8)
    variety: int = 0

    def __post_init__(self) -> None:
        if self.lighting not in {"random", *LIGHTING}:
            msg = f"lighting must be random|{'|'.join(LIGHTING)}, got {self.lighting!r}"
            raise ConfigError(msg)
        if self.layout not in {"random", *LAYOUTS}:
            msg = f"layout must be random|{'|'.join(LAYOUTS)}, got {self.layout!r}"
            raise ConfigError(msg)
        check_variety(self.variety)
        if self.layout == "highway" and self.variety < 2:
            msg = "layout highway needs variety 2"
            raise ConfigError(msg)
        lo, hi = self.camera_height_m
        if not 0.5 <= lo <= hi <= 4.0:
            msg = f"camera height range must satisfy 0.5 <= min <= max <= 4 m, got {self.camera_height_m}"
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
    layout: str
    sun: np.ndarray
    ambient: float
    gain: float
    sky: float
    lighting: str
    shot_noise_hz: float
    textures: TextureBank = field(repr=False)
    #: cross streets: centre Z (m) and half width of each (asphalt across the whole X range)
    cross_z: np.ndarray = field(default_factory=lambda: np.empty(0))
    cross_half_width: np.ndarray = field(default_factory=lambda: np.empty(0))
    #: sidewalk width of the main road (m)
    sidewalk: float = 0.0

    def boxes_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Box corners (N, 3) at time ``t_s``."""
        off = self.box_vel * t_s
        return self.box_min + off, self.box_max + off

    def on_road(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Whether ground points are asphalt: the main road or a cross street."""
        road = np.abs(x) < self.road_half_width
        for zc, w in zip(self.cross_z.tolist(), self.cross_half_width.tolist(), strict=True):
            road |= np.abs(z - zc) < w
        return road

    def keep_boxes(self, keep: np.ndarray) -> Scene:
        """The scene with only the boxes where ``keep`` is true."""
        return replace(
            self,
            box_min=self.box_min[keep],
            box_max=self.box_max[keep],
            box_vel=self.box_vel[keep],
            box_material=self.box_material[keep],
            box_gain=self.box_gain[keep],
        )


def _street_side(
    rng: np.random.Generator,
    side: int,
    x_front: float,
    length: float,
    ground_y: float,
    setback_range: tuple[float, float] = (0.0, 4.0),
) -> list[tuple]:
    """Buildings along one side: (min, max, material) with gaps backed by a second row."""
    out = []
    z = -30.0
    facades = [MATERIALS["facade_windows"], MATERIALS["facade_brick"], MATERIALS["facade_panels"]]
    while z < length + 80.0:
        width = rng.uniform(8.0, 35.0)
        setback = rng.uniform(*setback_range)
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


def _trees(rng: np.random.Generator, side: int, x: float, length: float, g: float, per_100m: float) -> list[tuple]:
    """Trees on one side: a trunk and 2-4 overlapping canopy boxes (irregular silhouettes), kept off the road."""
    out = []
    for z in np.sort(rng.uniform(-10.0, length + 60.0, rng.poisson(per_100m * length / 100.0))):
        trunk_h = rng.uniform(2.2, 3.5)
        r = rng.uniform(0.1, 0.25)
        out.append(((x - r, g - trunk_h, z - r), (x + r, g, z + r), MATERIALS["pole"]))
        for _ in range(int(rng.integers(2, 5))):
            w, h, d = rng.uniform(1.0, 3.0, 3)
            cx = x + side * rng.uniform(0.0, 1.0)  # canopies lean away from the road
            cz = z + rng.uniform(-1.0, 1.0)
            top = g - trunk_h - rng.uniform(-0.3, 2.5)
            out.append(((cx - w / 2, top - h, cz - d / 2), (cx + w / 2, top, cz + d / 2), MATERIALS["foliage"]))
    return out


def _parking_rows(rng: np.random.Generator, side: int, x0: float, rows: int, length: float, g: float) -> list[tuple]:
    """Rows of cars parked across the travel direction (parking lots beside an open road)."""
    out = []
    for k in range(rows):
        x = side * (x0 + 2.0 + k * 6.0)
        for z in np.arange(-10.0, length + 60.0, rng.uniform(2.4, 3.0)):
            if rng.random() < rng.uniform(0.3, 0.9):
                h, ln = rng.uniform(1.3, 1.9), rng.uniform(3.8, 5.0)
                out.append(((x - ln / 2, g - h, z), (x + ln / 2, g, z + 1.8), MATERIALS["car"]))
    return out


def _people(
    rng: np.random.Generator, side: int, x0: float, width: float, length: float, g: float, per_100m: float
) -> tuple[list[tuple], list[tuple]]:
    """Pedestrians (1-2 m/s) and some cyclists (4-7 m/s) moving along one sidewalk; (boxes, velocities)."""
    boxes, vels = [], []
    for z in rng.uniform(-10.0, length + 60.0, rng.poisson(per_100m * length / 100.0)):
        x = side * (x0 + rng.uniform(0.3, max(0.31, width - 0.3)))
        cyclist = rng.random() < 0.2
        h = rng.uniform(1.5, 1.95)
        ln = 1.7 if cyclist else rng.uniform(0.3, 0.45)
        half = rng.uniform(0.2, 0.3)
        speed = rng.uniform(4.0, 7.0) if cyclist else rng.uniform(0.8, 1.8)
        boxes.append(((x - half, g - h, z), (x + half, g, z + ln), MATERIALS["person"]))
        vels.append((0.0, 0.0, speed * (1 if rng.random() < 0.5 else -1)))
    return boxes, vels


def _urban(
    rng: np.random.Generator, layout: str, road: float, sidewalk: float, config: SceneConfig, g: float
) -> tuple[list[tuple], list[tuple]]:
    """Boxes and velocities of a street-like layout: buildings, parked/moving cars, poles, trees, people."""
    spec = LAYOUTS[layout]
    boxes: list[tuple] = []
    if config.buildings and spec["setback"] is not None:
        for side in (-1, 1):
            boxes += _street_side(rng, side, road + sidewalk, config.length_m, g, spec["setback"])
    elif config.buildings:  # open layouts: a far skyline, or nothing
        for side in (-1, 1):
            if rng.random() < 0.6:
                far = road + sidewalk + rng.uniform(25.0, 60.0)
                boxes += _street_side(rng, side, far, config.length_m, g, (0.0, 15.0))
    car = MATERIALS["car"]
    for side in (-1, 1):
        parked = config.parked_cars_per_100m * spec["parked"]
        if layout == "alley" and side > 0:
            parked = 0.0  # the ego vehicle drives on the right half of a narrow alley
        n = rng.poisson(parked * config.length_m / 100.0)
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
        if spec["rows"]:
            boxes += _parking_rows(
                rng, side, road + sidewalk, int(rng.integers(0, spec["rows"] + 1)), config.length_m, g
            )
        trees = rng.uniform(*spec["trees"]) if config.trees else 0.0
        boxes += _trees(rng, side, side * (road + 0.6 * sidewalk + 0.4), config.length_m, g, trees)
    vels = [(0.0, 0.0, 0.0)] * len(boxes)
    for side in (-1, 1):
        density = rng.uniform(*spec["people"]) if config.people else 0.0
        people, people_vel = _people(rng, side, road, sidewalk, config.length_m, g, density)
        boxes += people
        vels += people_vel
    lo, hi = spec["moving"]
    moving = config.moving_cars if layout == "street" else int(rng.integers(lo, hi + 1))
    for _ in range(moving):
        lane_x = -0.45 * road if layout != "avenue" else -rng.uniform(0.2, 0.8) * road
        z0 = rng.uniform(10.0, config.length_m + 60.0)
        speed = rng.uniform(3.0, 15.0) * (1 if rng.random() < 0.5 else -1)
        h = rng.uniform(1.3, 1.8)
        boxes.append(((lane_x - 0.9, g - h, z0), (lane_x + 0.9, g, z0 + 4.5), car))
        vels.append((0.0, 0.0, speed))
    return boxes, vels


def _vehicle(rng: np.random.Generator, x: float, z: float, g: float, along_x: int = 0) -> tuple:
    """A car (or, one time in four, a truck) centred on ``x`` from ``z`` on; ``along_x`` +-1 turns it to
    lie centred on ``z`` from ``x`` on in that direction of X."""
    if rng.random() < 0.25:
        half, h, ln = 1.25, rng.uniform(3.2, 4.0), rng.uniform(8.0, 16.0)
    else:
        half, h, ln = 0.9, rng.uniform(1.3, 1.8), rng.uniform(3.8, 5.0)
    if along_x:
        xs = sorted((x, x + along_x * ln))
        return ((xs[0], g - h, z - half), (xs[1], g, z + half), MATERIALS["car"])
    return ((x - half, g - h, z), (x + half, g, z + ln), MATERIALS["car"])


def _highway(
    rng: np.random.Generator, road: float, shoulder: float, config: SceneConfig, g: float, lane_x: float
) -> tuple[list[tuple], list[tuple]]:
    """A divided highway: guardrails, a concrete median, noise walls or a far skyline, light poles,
    bridges overhead, and fast traffic in every lane but the ego's (``lane_x``)."""
    z0, z1 = -10.0, config.length_m + 60.0
    pole, concrete = MATERIALS["pole"], MATERIALS["sidewalk"]
    boxes: list[tuple] = [((-0.3, g - 0.9, z0), (0.3, g, z1), concrete)]
    for side in (-1, 1):
        x = side * (road + 0.4)
        boxes.append(((x - 0.15, g - 0.75, z0), (x + 0.15, g, z1), pole))
        if config.buildings and rng.random() < 0.4:
            x = side * (road + shoulder + rng.uniform(0.5, 6.0))
            xs = sorted((x, x + side * 0.4))
            boxes.append(((xs[0], g - rng.uniform(2.5, 5.0), z0), (xs[1], g, z1), MATERIALS["facade_panels"]))
        elif config.buildings and rng.random() < 0.6:
            far = road + shoulder + rng.uniform(30.0, 80.0)
            boxes += _street_side(rng, side, far, config.length_m, g, (0.0, 20.0))
        if config.trees:
            boxes += _trees(rng, side, side * (road + shoulder + 1.5), config.length_m, g, rng.uniform(0.0, 3.0))
        for z in np.sort(rng.uniform(z0, z1, rng.poisson(2.0 * config.length_m / 100.0))):
            x = side * (road + 0.9)
            boxes.append(((x - 0.12, g - rng.uniform(8.0, 11.0), z - 0.12), (x + 0.12, g, z + 0.12), pole))
    span = road + shoulder + 15.0
    for z in rng.uniform(20.0, config.length_m, rng.poisson(rng.uniform(0.0, 1.0) * config.length_m / 150.0)):
        under = g - rng.uniform(5.8, 7.0)
        deck = rng.uniform(8.0, 14.0)
        boxes.append(((-span, under - 1.2, z), (span, under, z + deck), concrete))
        for x in (-(road + 1.5), 0.0, road + 1.5):
            boxes.append(((x - 0.4, under, z + deck / 2 - 0.6), (x + 0.4, g, z + deck / 2 + 0.6), concrete))
    vels = [(0.0, 0.0, 0.0)] * len(boxes)
    lanes = [lane_x + 3.5 * k for k in range(-4, 5) if k and 1.5 < lane_x + 3.5 * k < road - 1.5]
    lanes += [-(1.9 + 3.5 * k) for k in range(4) if 1.9 + 3.5 * k < road - 1.5]
    lo, hi = LAYOUTS["highway"]["moving"]
    for _ in range(int(rng.integers(lo, hi + 1)) if lanes else 0):
        x = float(rng.choice(lanes))
        boxes.append(_vehicle(rng, x, rng.uniform(-20.0, z1), g))
        vels.append((0.0, 0.0, rng.uniform(15.0, 32.0) * (1 if x > 0 else -1)))
    return boxes, vels


def _cross_streets(
    rng: np.random.Generator,
    layout: str,
    road: float,
    sidewalk: float,
    config: SceneConfig,
    g: float,
    boxes: list[tuple],
    vels: list[tuple],
) -> tuple[np.ndarray, np.ndarray, list[tuple], list[tuple]]:
    """Intersections: (centres, half widths, boxes, velocities) with gaps cut through the street's
    buildings, buildings down each side street, cars queued at the kerb and cars driving away.

    Cross traffic keeps to lanes the ego never enters (queues stop short of the main road, moving
    cars only leave it on the left), so a right turn into any cross street stays clear."""
    block, width = CROSS_STREETS[layout]
    centres = [float(rng.uniform(15.0, 50.0))]
    while centres[-1] < config.length_m:
        centres.append(centres[-1] + float(rng.uniform(*block)))
    half = rng.uniform(*width, len(centres))
    walk = rng.uniform(1.5, 3.5, len(centres))
    facades = {MATERIALS[m] for m in ("facade_windows", "facade_brick", "facade_panels")}
    for zc, w, wk in zip(centres, half.tolist(), walk.tolist(), strict=True):
        kept: list[tuple] = []
        kept_v: list[tuple] = []
        for (lo, hi, mat), v in zip(boxes, vels, strict=True):
            if any(v):
                kept.append((lo, hi, mat))
                kept_v.append(v)
                continue
            cut = w + wk if mat in facades else w + 0.5
            if hi[2] <= zc - cut or lo[2] >= zc + cut:
                kept.append((lo, hi, mat))
                kept_v.append(v)
            elif mat in facades:  # a building is cut back to the side street's kerbs
                for a, b in ((lo[2], zc - cut), (zc + cut, hi[2])):
                    if b - a > 2.0:
                        kept.append(((lo[0], lo[1], a), (hi[0], hi[1], b), mat))
                        kept_v.append(v)
        boxes, vels = kept, kept_v
        added: list[tuple] = []
        for xside in (-1, 1):
            for zside in (-1, 1):
                if config.buildings:
                    for (a0, y0, b0), (a1, y1, b1), mat in _street_side(rng, zside, w + wk, 60.0, g):
                        if b1 > 0.5:
                            xs = sorted((xside * (road + sidewalk + max(b0, 0.0)), xside * (road + sidewalk + b1)))
                            added.append(((xs[0], y0, zc + a0), (xs[1], y1, zc + a1), mat))
            lane_z = zc + 0.45 * w * (1 if xside > 0 else -1)  # traffic heading for the main road keeps right
            x = xside * (road + 0.5 * sidewalk + 0.5)
            for _ in range(int(rng.integers(0, 4))):
                added.append(_vehicle(rng, x, lane_z, g, along_x=xside))
                x = added[-1][1 if xside > 0 else 0][0] + xside * rng.uniform(1.0, 3.0)
        boxes = boxes + added
        vels = vels + [(0.0, 0.0, 0.0)] * len(added)
        for _ in range(int(rng.integers(0, 3))):  # leaving to the left, in the lane away from the main road
            boxes.append(_vehicle(rng, -(road + rng.uniform(1.0, 40.0)), zc + 0.45 * w, g, along_x=-1))
            vels.append((-rng.uniform(3.0, 12.0), 0.0, 0.0))
    return np.array(centres, float), half, boxes, vels


def make_scene(rng: np.random.Generator, config: SceneConfig) -> Scene:
    """Random world of one layout (street-like, or a highway with variety 2), cross streets with variety 2."""
    layout = config.layout
    if layout == "random":
        weights = LAYOUT_P_WIDE if config.variety >= 2 else LAYOUT_P
        layout = str(rng.choice(list(weights), p=list(weights.values())))
    spec = LAYOUTS[layout]
    ground_y = rng.uniform(*config.camera_height_m)
    road = rng.uniform(*spec["road"])
    sidewalk = rng.uniform(*spec["sidewalk"])
    if layout == "highway":
        boxes, vels = _highway(rng, road, sidewalk, config, ground_y, TRAJECTORY_LANE * road)
    else:
        boxes, vels = _urban(rng, layout, road, sidewalk, config, ground_y)
    cross_z = cross_w = np.empty(0)
    if config.variety >= 2 and layout in CROSS_STREETS:
        cross_z, cross_w, boxes, vels = _cross_streets(rng, layout, road, sidewalk, config, ground_y, boxes, vels)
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
        layout=layout,
        sun=sun,
        ambient=float(rng.uniform(0.3, 0.6)),
        gain=float(rng.uniform(g_lo, g_hi)),
        sky=float(rng.uniform(0.8, 1.0) if lighting == "day" else rng.uniform(0.1, 0.5)),
        lighting=lighting,
        shot_noise_hz=float(rng.uniform(n_lo, n_hi)),
        textures=make_texture_bank(rng, config.texture_size),
        cross_z=cross_z,
        cross_half_width=cross_w,
        sidewalk=float(sidewalk),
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

    Rotations depend on arc length so a stopped vehicle is perfectly still.  A right turn
    (``turn_s`` finite) bends the lane's centre line by 90 deg on an arc of ``turn_radius``
    from arc length ``turn_s`` on; the weaving then acts across the new heading.
    """

    t_grid: np.ndarray
    s_grid: np.ndarray
    lane_x: float
    lateral: tuple
    yaw: tuple
    pitch: tuple
    roll: tuple
    bounce: tuple
    pitch_bias: float = 0.0
    turn_s: float = math.inf
    turn_radius: float = 0.0

    def arc_length(self, t_s: float) -> float:
        return float(np.interp(t_s, self.t_grid, self.s_grid))

    def speed(self, t_s: float) -> float:
        """Ego speed (m/s), finite difference of the arc length."""
        return (self.arc_length(t_s + 1e-3) - self.arc_length(t_s - 1e-3)) / 2e-3

    def centre_line(self, s: float) -> tuple[float, float, float]:
        """(x, z, heading) of the lane centre at arc length ``s``; heading 0 is +Z, pi/2 is +X."""
        if s <= self.turn_s:
            return self.lane_x, s, 0.0
        r = self.turn_radius
        phi = (s - self.turn_s) / r
        if phi < math.pi / 2:
            return self.lane_x + r * (1.0 - math.cos(phi)), self.turn_s + r * math.sin(phi), phi
        return self.lane_x + r + (s - self.turn_s - r * math.pi / 2), self.turn_s + r, math.pi / 2

    def pose(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,), R (3, 3) camera->world) at time ``t_s``."""
        s = self.arc_length(t_s)
        x, z, heading = self.centre_line(s)
        lat = _eval(self.lateral, s)
        pos = np.array([x + lat * math.cos(heading), -_eval(self.bounce, s), z - lat * math.sin(heading)])
        yaw = heading + math.atan(_eval(self.lateral, s, derivative=True)) + _eval(self.yaw, s)
        pitch, roll = _eval(self.pitch, s) + self.pitch_bias, _eval(self.roll, s)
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
    yaw_deg: float = 3.0,
    pitch_bias_deg: float = 0.0,
    slow: bool = False,
) -> Trajectory:
    """Cruise segments of random speed with smooth transitions and occasional stops.

    ``yaw_deg`` is the amplitude of the heading wiggle (larger values look like bends and
    lane changes); ``pitch_bias_deg`` tilts the camera for the whole sequence (mounting pitch).
    ``slow`` adds crawling segments (0.5-3 m/s, one in five) and stops of up to 6 s: slow motion
    gives few events, and a model that never saw it reads the sparse scene as far away.
    """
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
        if stop and slow:
            n = int(rng.uniform(1.5, 6.0) / dt)
        if not stop and slow and rng.random() < 0.2:
            target[i : i + n] = rng.uniform(min(0.5, hi), min(3.0, hi))
        else:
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
        lane_x=TRAJECTORY_LANE * road_half_width,
        lateral=_wiggle(rng, 0.4 * rot, (40.0, 120.0)),
        yaw=_wiggle(rng, math.radians(yaw_deg) * rot, (15.0 * yaw_deg / 3.0, 60.0 * yaw_deg / 3.0)),
        pitch=_wiggle(rng, math.radians(1.0) * rot, (5.0, 30.0)),
        pitch_bias=math.radians(pitch_bias_deg),
        roll=_wiggle(rng, math.radians(1.0) * rot, (8.0, 40.0)),
        bounce=_wiggle(rng, 0.03 * rot, (3.0, 12.0)),
    )


def right_turn(rng: np.random.Generator, traj: Trajectory, scene: Scene, seconds: float) -> Trajectory:
    """``traj`` turning right into the first cross street it reaches halfway in ``seconds`` (else unchanged).

    The radius keeps the arc inside the main road's kerb line and sidewalk (clear of the corner's
    buildings), and the turn ends in the side street's right-hand lane."""
    reach = traj.arc_length(seconds)
    r_max = scene.road_half_width + scene.sidewalk - traj.lane_x - 0.5
    for zc, w in sorted(zip(scene.cross_z.tolist(), scene.cross_half_width.tolist(), strict=True)):
        radius = float(rng.uniform(0.6, 1.0) * r_max)
        s_turn = zc - 0.4 * w - radius
        if radius > 1.5 and s_turn > 5.0 and s_turn + radius * math.pi / 4 < reach:
            return replace(traj, turn_s=s_turn, turn_radius=radius)
    return traj


def clear_path(scene: Scene, traj: Trajectory, seconds: float, margin_m: float = 0.6) -> Scene:
    """``scene`` without the boxes the camera would come within ``margin_m`` of during ``seconds``
    (at their position at that time): parked cars on a turn's inside, a pedestrian on the corner."""
    t = np.arange(0.0, seconds + 1.0, 0.01)
    pos = np.array([traj.pose(x)[0] for x in t])[:, None, :]
    hit = np.zeros(len(scene.box_min), bool)
    for k in range(0, len(t), 100):  # bounded memory: 100 instants x boxes at a time
        off = scene.box_vel[None] * t[k : k + 100, None, None]
        lo = scene.box_min[None] + off - margin_m
        hi = scene.box_max[None] + off + margin_m
        hit |= ((pos[k : k + 100] > lo) & (pos[k : k + 100] < hi)).all(-1).any(0)
    return scene.keep_boxes(~hit) if hit.any() else scene

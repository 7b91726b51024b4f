"""Correct the depth's metric scale from the camera's known mounting height over a flat ground.

A monocular network has to guess the camera's height above the ground from the scene, and the
ground rows of an image look alike from 1 m and from 2.4 m up.  On the simulator's 18 val346
sequences (heights 1.25-2.35 m) the shipped model predicts as if from about 1.7 m: a camera
2.35 m up gets depth 1.3-1.5x too short, δ1 as low as 0.12-0.40.  A robot knows its camera's
height and pitch, and with them the depth of every ground pixel of a flat road is geometry:

    Z(v) = h / (cos(pitch) (v - cy) / fy - sin(pitch))

(rows ``v`` below the horizon; pitch positive when the optical axis points above the horizon).
This stage compares the predicted depth with that plane in the bottom ``band_fraction`` of the
image, takes the median log ratio (robust to a car or a kerb in part of the band), and scales
the whole depth image by the median of the last ``history`` stepped windows' ratios, clamped
to ``[1 / max_factor, max_factor]``; the far end stays the encoding's clip distance.  A wrong
height gives a wrong scale, which is worse than none.

Two consequences of the same street geometry then shape the scaled image:

* **The plane bounds the depth.**  A ray below the horizon meets the flat road at ``Z(v)`` unless
  something stands in front of it, so no pixel there is farther than the road's depth.
* **Depth does not fall going up a column** (``monotone_columns``): in a street every surface
  stands on the road, and what is seen above an object is behind it, so a pixel predicted nearer
  than ``columns_within_m`` takes the nearest depth above it in its column.  Pixels predicted
  farther keep theirs: there the network mostly sees sky and far facades, which a near value
  above would drag in (val18 RMSE 7.7 -> 9.1 m when the rule covered them).  Overhangs break the
  rule (bridges, tunnels, tree canopies, ceilings), so it can be turned off on its own.

On the 18 val346 sequences (evaluate's metric, per-frame means; the network alone 0.300 / 7.95 /
0.603) with the recorded height and pitch, abs_rel / RMSE / δ1: the scale alone 0.236 / 7.75 /
0.719, with the bound 0.225 / 7.73 / 0.727, with both priors 0.208 / 7.72 / 0.729.  The column
rule without a known height lost δ1 (0.602), so it comes only with the stage.  Off unless a height
is given; a scale from the network's own long-run implied height instead ("auto") gained on val
but not on the tests, so it was left out (the model card).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from e2depth_ros.errors import ConfigError

if TYPE_CHECKING:
    from e2depth_ros.depth_encoding import DepthEncoding

__all__ = ["MAX_PITCH_DEG", "GroundScale", "GroundScaleConfig"]

#: beyond it the bottom rows may not see the ground, or the horizon leaves the image
MAX_PITCH_DEG = 45.0


@dataclass(frozen=True)
class GroundScaleConfig:
    """The mounting and the rule's settings (module docstring).

    ``camera_height_m``: the optical centre's height above the ground; ``pitch_deg``: the optical
    axis' angle above the horizon (negative when tilted down); ``principal_row``: cy in pixels of
    the depth image, pixel centres at integer rows as in a CameraInfo's ``K`` (None: the camera's,
    passed to :meth:`GroundScale.update` and :meth:`GroundScale.apply`, else the centre row).
    The other defaults were chosen on the 18 val346
    sequences: the bottom 15 % of the rows, ground up to 40 m, a median over 5 windows (0.25 s,
    so that one window whose band a passing car fills does not set the scale alone; a single
    window scored 0.003 abs_rel better), at least 10 % of the band's pixels valid;
    ``monotone_columns`` the street prior of the module docstring (off where things overhang) for
    pixels predicted nearer than ``columns_within_m`` (20 m: on val18 also 30 m and 50 m gained
    abs_rel and δ1, at an RMSE worse than the scale's alone).
    """

    camera_height_m: float
    pitch_deg: float = 0.0
    principal_row: float | None = None
    band_fraction: float = 0.15
    max_ground_m: float = 40.0
    history: int = 5
    min_valid_fraction: float = 0.1
    max_factor: float = 2.5
    monotone_columns: bool = True
    columns_within_m: float = 20.0

    @classmethod
    def for_mounting(
        cls, camera_height_m: float, pitch_deg: float, *, monotone_columns: bool = True
    ) -> GroundScaleConfig | None:
        """The settings for a camera mounted ``camera_height_m`` up; None at 0, the node's and CLIs' "off"."""
        if camera_height_m == 0:
            return None
        return cls(camera_height_m=camera_height_m, pitch_deg=pitch_deg, monotone_columns=monotone_columns)

    def describe(self) -> str:
        """One line for the log: the mounting, and whether the column rule is on."""
        columns = f", near depth monotone up columns (< {self.columns_within_m:g} m)" if self.monotone_columns else ""
        return (
            f"ground scale: camera {self.camera_height_m:g} m above the ground, pitch {self.pitch_deg:g} deg{columns}"
        )

    def __post_init__(self) -> None:
        checks = (
            ("camera_height_m", self.camera_height_m, 0.0, 100.0),
            ("band_fraction", self.band_fraction, 0.0, 0.5),
            ("max_ground_m", self.max_ground_m, 0.0, 1e4),
            ("min_valid_fraction", self.min_valid_fraction, 0.0, 1.0),
            ("columns_within_m", self.columns_within_m, 0.0, 1e4),
        )
        for name, value, lo, hi in checks:
            if not (math.isfinite(value) and lo < value <= hi):
                msg = f"ground scale: {name} must be in ({lo}, {hi}], got {value}"
                raise ConfigError(msg)
        if not (math.isfinite(self.pitch_deg) and abs(self.pitch_deg) < MAX_PITCH_DEG):
            msg = f"ground scale: pitch_deg must be within +-{MAX_PITCH_DEG:g} degrees, got {self.pitch_deg}"
            raise ConfigError(msg)
        if self.history < 1:
            msg = f"ground scale: history must be >= 1 window, got {self.history}"
            raise ConfigError(msg)
        if not (math.isfinite(self.max_factor) and self.max_factor > 1.0):
            msg = f"ground scale: max_factor must be > 1, got {self.max_factor}"
            raise ConfigError(msg)
        if self.principal_row is not None and not math.isfinite(self.principal_row):
            msg = f"ground scale: principal_row must be a finite number of pixels, got {self.principal_row}"
            raise ConfigError(msg)


class GroundScale:
    """One stream's scale correction: ``update`` with each stepped depth, ``apply`` to each published one."""

    def __init__(self, config: GroundScaleConfig) -> None:
        self.config = config
        self._ratios: deque[float] = deque(maxlen=config.history)
        self._factor = 1.0
        self._plane: np.ndarray | None = None
        self._plane_key: tuple | None = None

    def reset(self) -> None:
        """Forget the ratios (a stream discontinuity or a new camera)."""
        self._ratios.clear()
        self._factor = 1.0

    @property
    def factor(self) -> float:
        """The scale now applied: the median of the recent ratios, clamped; 1 before any."""
        return self._factor

    def _ground_rows(self, height: int, focal_px: float, principal_row: float | None) -> np.ndarray:
        """(height,) depth of the flat ground in each row; NaN at and above the horizon."""
        cfg = self.config
        cy = next(r for r in (cfg.principal_row, principal_row, (height - 1) / 2.0) if r is not None)
        key = (height, focal_px, cy)
        if self._plane_key != key:
            rows = np.arange(height, dtype=np.float64)
            pitch = math.radians(cfg.pitch_deg)
            den = math.cos(pitch) * (rows - cy) / focal_px - math.sin(pitch)
            with np.errstate(divide="ignore", invalid="ignore"):
                self._plane = np.where(den > 0, cfg.camera_height_m / den, np.nan)
            self._plane_key = key
        return self._plane

    def update(self, depth_m: np.ndarray, focal_px: float, principal_row: float | None = None) -> bool:
        """Add the ratio of one stepped (H, W) depth image in metres; False (none added) if the band is unusable.

        ``principal_row``: the camera's cy (px), unless the config sets one; None: the centre row.
        """
        cfg = self.config
        band = max(1, round(cfg.band_fraction * depth_m.shape[0]))
        plane = self._ground_rows(depth_m.shape[0], focal_px, principal_row)[-band:]
        pred = depth_m[-band:]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.log(np.where(plane <= cfg.max_ground_m, plane, np.nan)[:, None] / pred)
        ratio = ratio[np.isfinite(ratio)]
        if ratio.size < cfg.min_valid_fraction * pred.size:
            return False
        self._ratios.append(float(np.median(ratio)))
        limit = math.log(cfg.max_factor)  # the factor changes only here: apply and the stats read it per window
        self._factor = math.exp(min(max(float(np.median(self._ratios)), -limit), limit))
        return True

    def apply(
        self,
        log_depth: np.ndarray,
        depth_m: np.ndarray,
        encoding: DepthEncoding,
        focal_px: float | None,
        principal_row: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(log depth, metres): scaled by :attr:`factor`, bounded by the plane and by the column above.

        The metres stay within the encoding's range and the log depth is re-encoded from them.
        Without a focal length the plane is unknown (no ratio either): the inputs come back as given.
        """
        if focal_px is None:
            return log_depth, depth_m
        depth = depth_m.astype(np.float32) * np.float32(self.factor)  # float32 throughout: this runs every window
        plane = self._ground_rows(depth_m.shape[0], focal_px, principal_row)
        bound = np.where(np.isfinite(plane), np.maximum(plane, encoding.min_depth), np.inf).astype(np.float32)
        np.minimum(depth, bound[:, None], out=depth)
        if self.config.monotone_columns:
            above = np.fmin.accumulate(depth, axis=0)  # the nearest depth at or above each pixel
            np.copyto(depth, above, where=depth < self.config.columns_within_m)
        np.minimum(depth, np.float32(encoding.max_depth), out=depth)
        return encoding.to_log(depth).astype(np.float32, copy=False), depth

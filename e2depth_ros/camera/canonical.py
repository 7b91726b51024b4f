"""``CanonicalCamera``: events into an ``s``-scaled grid, predicted depth back to the sensor.

Pixel centres map as in ``Camera.scaled``: sensor pixel ``x`` sits at ``(x + 0.5) s - 0.5``
in the network grid, which is ``round(W s) x round(H s)`` pixels.  The principal point
moves with it, and the focal length becomes ``s f = f_c`` exactly, which is all the
network needs; distortion is untouched (rectification is out of scope: a distorted
camera stays distorted, only rescaled).

Sub-pixel positions, three choices (``splat``), measured on the smoke model
(``test_canonical_end_to_end``; one street scene rendered at f and 2f, mean
|log-depth difference| between the two, normalised units):

* ``area`` (default): each sensor pixel is a square that covers parts of at most
  2x2 network cells when downscaling; its contribution is split by the overlapping
  areas (a box filter, exact for any s <= 1: density stays uniform even at s = 0.47).
  For s > 1 (a camera with a shorter focal length than the model's) it splats bilinearly.
* ``nearest``: the whole contribution goes to the cell containing the pixel centre;
  equal to ``area`` at s = 1/2, 1/3, ..., but uneven (stripes of 2 and 3 pixels per
  cell) at other scales.
* ``bilinear``: the four cells nearest to the pixel centre, bilinear weights.  It blurs
  every edge over about three cells, which the network never saw in training: 2.5x the
  error of ``nearest`` at s = 1/2 (0.093 vs 0.037).

Border positions are clamped to the grid, so no event is lost at the edges.
Border positions are clamped to the grid, so no event is lost at the edges.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from e2depth_ros.camera.resample import resample_nan_aware
from e2depth_ros.errors import ConfigError
from e2depth_ros.events.voxel_grid import VoxelGridBuilder, sensor_coordinates

__all__ = ["SPLAT_MODES", "CanonicalCamera", "voxel_builder"]

SPLAT_MODES = ("area", "nearest", "bilinear")


@dataclass(frozen=True)
class CanonicalCamera:
    """The transform for one sensor size and one scale ``s = canonical focal / input focal``."""

    sensor_width: int
    sensor_height: int
    scale: float
    splat: str = "area"
    network_width: int = field(init=False)
    network_height: int = field(init=False)

    def __post_init__(self) -> None:
        if self.splat not in SPLAT_MODES:
            msg = f"splat must be one of {SPLAT_MODES}, got {self.splat!r}"
            raise ConfigError(msg)
        if not (np.isfinite(self.scale) and 0.02 <= self.scale <= 50.0):
            msg = f"canonical camera scale {self.scale} is out of range [0.02, 50]: check the focal lengths"
            raise ConfigError(msg)
        if self.sensor_width < 1 or self.sensor_height < 1:
            msg = f"sensor size must be positive, got {self.sensor_width}x{self.sensor_height}"
            raise ConfigError(msg)
        object.__setattr__(self, "network_width", max(1, round(self.sensor_width * self.scale)))
        object.__setattr__(self, "network_height", max(1, round(self.sensor_height * self.scale)))

    @property
    def taps(self) -> int:
        """Network cells each event touches."""
        return 1 if self.splat == "nearest" else 4

    def map_pixels(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Sensor pixels -> network cells: ``(cells (N, taps) flat intp, weights (N, taps) or None, inside)``.

        ``inside`` (N,) bool marks events within the sensor (None: all are); the caller
        drops and counts the others, as without the transform.  Weights of one event sum to 1.
        """
        x, y, inside_or_none = sensor_coordinates(x, y, self.sensor_width, self.sensor_height)
        nw, nh = self.network_width, self.network_height
        if self.splat == "nearest":
            cx = np.minimum(((x + 0.5) * self.scale).astype(np.intp), nw - 1)
            cy = np.minimum(((y + 0.5) * self.scale).astype(np.intp), nh - 1)
            return (cy * nw + cx)[:, None], None, inside_or_none
        if self.splat == "area" and self.scale <= 1.0:
            x0, x1, ax = self._area_taps(x, nw)
            y0, y1, ay = self._area_taps(y, nh)
        else:
            fx = np.clip((x + 0.5) * self.scale - 0.5, 0.0, nw - 1)
            fy = np.clip((y + 0.5) * self.scale - 0.5, 0.0, nh - 1)
            x0, y0 = fx.astype(np.intp), fy.astype(np.intp)
            ax, ay = fx - x0, fy - y0
            x1, y1 = np.minimum(x0 + 1, nw - 1), np.minimum(y0 + 1, nh - 1)
        cells = np.stack([y0 * nw + x0, y0 * nw + x1, y1 * nw + x0, y1 * nw + x1], axis=1)
        weights = np.stack([(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay], axis=1)
        return cells, weights, inside_or_none

    def _area_taps(self, v: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixel ``[v, v + 1)`` covers ``[v s, (v + 1) s)`` of the grid: (first cell, second cell, second's share)."""
        lo = v * self.scale
        c0 = np.minimum(lo.astype(np.intp), n - 1)
        share = np.clip((lo + self.scale - (c0 + 1)) / self.scale, 0.0, 1.0)
        return c0, np.minimum(c0 + 1, n - 1), share

    def to_sensor(self, network_map: np.ndarray) -> np.ndarray:
        """(..., network_height, network_width) -> (..., sensor_height, sensor_width), NaN-aware bilinear.

        Use it on log depth (the network's output), not metres: depth varies smoothly in log.
        """
        self._check(network_map, (self.network_height, self.network_width))
        return resample_nan_aware(network_map, self.sensor_height, self.sensor_width, self.scale)

    def to_network(self, sensor_map: np.ndarray) -> np.ndarray:
        """(..., sensor_height, sensor_width) -> network grid (training targets), NaN-aware bilinear."""
        self._check(sensor_map, (self.sensor_height, self.sensor_width))
        return resample_nan_aware(sensor_map, self.network_height, self.network_width, 1.0 / self.scale)

    def describe(self) -> dict:
        """The JSON/diagnostics summary (scale, network and sensor resolution, splat)."""
        return {
            "scale": round(self.scale, 6),
            "sensor_resolution": [self.sensor_width, self.sensor_height],
            "network_resolution": [self.network_width, self.network_height],
            "splat": self.splat,
        }

    @staticmethod
    def _check(array: np.ndarray, shape: tuple[int, int]) -> None:
        if tuple(np.shape(array)[-2:]) != shape:
            msg = f"expected a (..., {shape[0]}, {shape[1]}) map, got {np.shape(array)}"
            raise ConfigError(msg)


def voxel_builder(num_bins: int, width: int, height: int, camera: CanonicalCamera | None) -> VoxelGridBuilder:
    """Normalising voxel builder for a ``width`` x ``height`` sensor: its own grid, or ``camera``'s network grid."""
    if camera is None:
        return VoxelGridBuilder(num_bins, width, height, normalize=True)
    return VoxelGridBuilder(num_bins, camera.network_width, camera.network_height, normalize=True, pixel_map=camera)

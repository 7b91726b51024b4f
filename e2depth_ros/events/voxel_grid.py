"""Events -> B x H x W voxel grid with the official E2Depth / E2VID semantics, fast.

Official semantics (``utils/event_tensor_utils.events_to_voxel_grid``):
``t* = (B-1) (t - t_first) / (t_last - t_first)`` in float64 (a zero span
counts as 1), polarity 0 -> -1, x and y truncated to int, and each event adds
``p (1 - d)`` to bin ``floor(t*)`` and ``p d`` to the next bin (``d`` the
fractional part), i.e. ``V[b] = sum p max(0, 1 - |t* - b|)``.  Instead of the
unbuffered ``np.add.at`` / ``index_add_`` of the official code we accumulate
with ``np.bincount`` on flat indices in float64 and round once to float32,
which is faster and at least as accurate (differences are float32 rounding of
the sequential sums).  Unlike the official code, events outside the sensor are
dropped and counted instead of being written into other cells.

A ``pixel_map`` (the canonical-camera stage, :class:`~e2depth_ros.camera.CanonicalCamera`)
sends each event to one or more cells of another grid with weights that multiply its
contribution; without one, the grid is the sensor's and nothing changes.
"""

from __future__ import annotations

from typing import Literal, Protocol

import numpy as np

from e2depth_ros.errors import ConfigError
from e2depth_ros.types import Window

__all__ = ["PixelMap", "VoxelGridBuilder", "events_to_voxel_grid", "normalize_voxel_grid", "sensor_coordinates"]

TimeNorm = Literal["events", "window"]
#: below ``cells / SMALL_INPUT_RATIO`` events one flat bincount beats per-bin runs
SMALL_INPUT_RATIO = 4


class PixelMap(Protocol):
    """Sensor pixels -> grid cells: ``(cells (N, k) flat intp, weights (N, k) or None, inside (N,) or None)``."""

    def map_pixels(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]: ...


def _check_geometry(num_bins: int, width: int, height: int) -> None:
    if num_bins < 1 or width < 1 or height < 1:
        msg = f"voxel grid needs num_bins, width, height >= 1, got {num_bins}, {width}, {height}"
        raise ConfigError(msg)


_BYTE_VALUES = np.arange(256)
#: float sign of every byte value read as int8 / as uint8 (p > 0 is ON, anything else OFF)
_SIGN_OF_BYTE = {
    "i": np.where(_BYTE_VALUES.astype(np.uint8).view(np.int8) > 0, 1.0, -1.0),
    "u": np.where(_BYTE_VALUES > 0, 1.0, -1.0),
    "b": np.where(_BYTE_VALUES > 0, 1.0, -1.0),
}


def _signs(p: np.ndarray) -> np.ndarray:
    """±1.0 per event; one-byte polarities go through a 256-entry table (much faster than ``np.where``)."""
    if p.dtype.itemsize == 1 and p.dtype.kind in _SIGN_OF_BYTE:
        return np.take(_SIGN_OF_BYTE[p.dtype.kind], p.view(np.uint8))
    return np.where(p > 0, 1.0, -1.0)


def sensor_coordinates(
    x: np.ndarray, y: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(x, y, inside)``: coordinates truncated toward zero and the in-bounds mask (None if all are).

    Unsigned integer coordinates (the decoders' u16) are range-checked in
    their own dtype and kept as they are; other dtypes are truncated to intp first.
    """
    x, y = np.asarray(x), np.asarray(y)
    if x.dtype.kind != "u" or y.dtype.kind != "u":
        x = x.astype(np.intp)
        y = y.astype(np.intp)
        inside = (x >= 0) & (x < width) & (y >= 0) & (y < height)
    else:
        inside = (x < width) & (y < height)
    return x, y, (None if inside.all() else inside)


def _pixel_index(x: np.ndarray, y: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Flat ``x + W y`` (intp) and the in-bounds mask (None if all are), see :func:`sensor_coordinates`."""
    x, y, inside = sensor_coordinates(x, y, width, height)
    pix = y.astype(np.intp)
    pix *= width
    pix += x
    return pix, inside


def events_to_voxel_grid(
    x: np.ndarray,
    y: np.ndarray,
    t: np.ndarray,
    p: np.ndarray,
    num_bins: int,
    width: int,
    height: int,
    *,
    t_range: tuple[int | float, int | float] | None = None,
    pixel_map: PixelMap | None = None,
) -> tuple[np.ndarray, int]:
    """Voxel grid of N events and the number of out-of-bounds events dropped.

    Args:
        x, y: (N,) pixel coordinates (any numeric dtype; truncated like ``astype(int)``).
        t: (N,) times, int64 ns or float64 s (units cancel), time-sorted.
        p: (N,) polarity, ±1 or 0/1 (0 counts as -1).
        num_bins, width, height: grid shape B, W, H.
        t_range: normalise time by these window bounds ``(t_start, t_end)``
            instead of the first and last event of the input.
        pixel_map: where each event lands in the (``width`` x ``height``) grid and with
            which weights; it also says which events are outside the sensor.

    Returns:
        ``(grid, dropped)``: float32 (B, H, W) and the count of events with
        ``x, y`` outside ``[0, W) x [0, H)``.  The official code keeps those
        and scribbles into neighbouring cells; here they are dropped after
        ``t_first``/``t_last`` are taken, so the remaining weights are unchanged.
    """
    _check_geometry(num_bins, width, height)
    t = np.asarray(t)
    n = int(t.shape[0])
    hw = width * height
    if n == 0:
        return np.zeros((num_bins, height, width), np.float32), 0
    if t_range is None:
        t0, t1 = t[0], t[-1]
    else:
        t0, t1 = t_range
    span = t1 - t0
    if span == 0:
        span = 1
    weights = None
    if pixel_map is None:
        pix, inside = _pixel_index(x, y, width, height)
    else:
        pix, weights, inside = pixel_map.map_pixels(x, y)
    pol = np.asarray(p)
    dropped = 0
    if inside is not None:
        dropped = n - int(np.count_nonzero(inside))
        pix, t, pol = (np.compress(inside, a, axis=0) for a in (pix, t, pol))
        if weights is not None:
            weights = np.compress(inside, weights, axis=0)
    ts = np.empty(t.shape[0], np.float64)
    np.subtract(t, t0, out=ts, casting="unsafe")  # exact difference in t's dtype, then one cast
    ts *= num_bins - 1
    ts /= float(span)
    sign = _signs(pol)
    if pix.ndim == 2:  # k cells per event, repeated in place so that time order survives
        taps = pix.shape[1]
        pix = pix.reshape(-1)
        ts = np.repeat(ts, taps)
        sign = np.repeat(sign, taps)
        if weights is not None:
            sign *= weights.reshape(-1)
    # per-bin runs pay off when events outnumber cells; small or unsorted inputs take one flat bincount
    if ts.size * SMALL_INPUT_RATIO < num_bins * hw or bool((ts[1:] < ts[:-1]).any()):
        acc = _accumulate_flat(ts, sign, pix, num_bins, hw)
    else:
        acc = _accumulate_sorted(ts, sign, pix, num_bins, hw)
    return acc.astype(np.float32).reshape(num_bins, height, width), dropped


def _accumulate_sorted(ts: np.ndarray, sign: np.ndarray, pix: np.ndarray, num_bins: int, hw: int) -> np.ndarray:
    """Float64 (B*H*W,) sums for time-sorted ``ts`` (which it overwrites).

    With sorted times the events whose lower bin is ``b`` form one contiguous
    run, found by ``searchsorted``; each run is accumulated with a small
    per-bin ``bincount`` (H*W cells, cache-resident) and needs no per-event
    bin index.  Events with ``t* < -1`` or ``t* >= B`` touch no bin.
    """
    edges = np.searchsorted(ts, np.arange(-1, num_bins + 1, dtype=np.float64), side="left")
    acc = np.zeros((num_bins, hw), np.float64)
    w_right = np.empty(int(np.diff(edges).max(initial=0)), np.float64)
    for b in range(-1, num_bins):
        lo, hi = int(edges[b + 1]), int(edges[b + 2])
        if lo == hi:
            continue
        weight = ts[lo:hi]  # consumed in place: t* -> fraction -> left weight
        weight -= b
        right = w_right[: hi - lo]
        np.multiply(sign[lo:hi], weight, out=right)
        np.subtract(sign[lo:hi], right, out=weight)
        if b >= 0:
            acc[b] += np.bincount(pix[lo:hi], weights=weight, minlength=hw)
        if b + 1 < num_bins:
            acc[b + 1] += np.bincount(pix[lo:hi], weights=right, minlength=hw)
    return acc.reshape(-1)


def _accumulate_flat(ts: np.ndarray, sign: np.ndarray, pix: np.ndarray, num_bins: int, hw: int) -> np.ndarray:
    """Float64 (B*H*W,) sums for times in any order: one bincount over shifted flat indices.

    Bins are shifted by one and padded with a sink bin at each end, so bins
    outside ``[0, B)`` need no masking pass.
    """
    lower = np.floor(ts)
    w_right = sign * (ts - lower)
    n = ts.shape[0]
    index = np.empty(2 * n, np.intp)
    weight = np.empty(2 * n, np.float64)
    np.subtract(sign, w_right, out=weight[:n])
    weight[n:] = w_right
    index[:n] = np.clip(lower, -1, num_bins) + 1
    index[n:] = np.clip(lower + 1, -1, num_bins) + 1
    index *= hw
    index[:n] += pix
    index[n:] += pix
    acc = np.bincount(index, weights=weight, minlength=(num_bins + 2) * hw)
    return acc[hw : (num_bins + 1) * hw]


def normalize_voxel_grid(grid: np.ndarray) -> np.ndarray:
    """Non-zero cells to zero mean and unit population std (only if std > 0), as official.

    Zeros stay zero.  Statistics are computed in float64; the result has the
    input's dtype and is a new array (the input is not modified).
    """
    out = np.array(grid, copy=True)
    mask = out != 0
    values = out[mask].astype(np.float64)
    if values.size == 0:
        return out
    mean = values.mean()
    std = values.std()
    if std > 0:
        out[mask] = (values - mean) / std
    return out


class VoxelGridBuilder:
    """Turns :class:`~e2depth_ros.types.Window` s into network inputs (B x H x W float32).

    ``time_norm="events"`` is the official behaviour (first/last event of the
    window); ``"window"`` normalises by the window bounds, so that bin b always
    covers the same fraction of the 50 ms and a sparse window is not stretched.
    With a ``pixel_map`` (canonical camera), ``width`` x ``height`` is the network grid.
    """

    def __init__(
        self,
        num_bins: int = 5,
        width: int = 346,
        height: int = 260,
        normalize: bool = True,
        time_norm: TimeNorm = "events",
        pixel_map: PixelMap | None = None,
    ) -> None:
        _check_geometry(num_bins, width, height)
        if time_norm not in ("events", "window"):
            msg = f"time_norm must be 'events' or 'window', got {time_norm!r}"
            raise ConfigError(msg)
        self.num_bins = num_bins
        self.width = width
        self.height = height
        self.normalize = normalize
        self.time_norm = time_norm
        self.pixel_map = pixel_map

    def build(self, window: Window) -> tuple[np.ndarray, int]:
        """(grid, dropped) for one window; events outside this builder's geometry are dropped."""
        ev = window.events
        t_range = (window.t_start_ns, window.t_end_ns) if self.time_norm == "window" else None
        grid, dropped = events_to_voxel_grid(
            ev.x, ev.y, ev.t, ev.p, self.num_bins, self.width, self.height, t_range=t_range, pixel_map=self.pixel_map
        )
        if self.normalize:
            grid = normalize_voxel_grid(grid)
        return grid, dropped

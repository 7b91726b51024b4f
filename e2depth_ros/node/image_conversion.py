"""Depth frames -> ``sensor_msgs`` messages (REP 118: 32FC1 metres, NaN invalid).

Which pixels are invalid (NaN): non-finite network outputs, and pixels outside the
valid range ``[min_range_m, max_range_m]`` (by default the model's representable
range ``[D_max e^-alpha, D_max]``, about 1.97-80 m, which the sigmoid output always
falls in; a narrower range is a user choice).  Optionally, pixels that saw no event
in the window (``mask_no_events``).  Valid pixels are never altered beyond clipping
float rounding at the range ends.
"""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import Image
from std_msgs.msg import Header

__all__ = [
    "DEPTH_ENCODING",
    "colorize_log_depth",
    "depth_image",
    "header",
    "mask_invalid",
    "rgb_image",
    "stamp_to_ns",
]

DEPTH_ENCODING = "32FC1"
_RANGE_RTOL = 1e-5

# Turbo colormap, polynomial approximation by A. Mikhailov (Google, Apache-2.0): 6th-order fit per channel.
_TURBO_COEFFS = np.array(
    [
        [0.13572138, 4.61539260, -42.66032258, 132.13108234, -152.94239396, 59.28637943],
        [0.09140261, 2.19418839, 4.84296658, -14.18503333, 4.27729857, 2.82956604],
        [0.10667330, 12.64194608, -60.58204836, 110.36276771, -89.90310912, 27.34824973],
    ]
)


def _turbo_lut() -> np.ndarray:
    x = np.linspace(0.0, 1.0, 256)
    powers = np.stack([x**k for k in range(6)])  # (6, 256)
    rgb = np.clip(_TURBO_COEFFS @ powers, 0.0, 1.0).T  # (256, 3)
    return np.round(rgb * 255.0).astype(np.uint8)


_TURBO_LUT = _turbo_lut()


def header(stamp_ns: int, frame_id: str) -> Header:
    """A header whose stamp is ``stamp_ns`` (event time, ns)."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame_id)


def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def mask_invalid(
    depth_m: np.ndarray, min_m: float, max_m: float, no_event_mask: np.ndarray | None = None
) -> np.ndarray:
    """(H, W) float32 metres with NaN where invalid (see module docstring); a new array."""
    d = np.asarray(depth_m, dtype=np.float32)
    lo, hi = np.float32(min_m), np.float32(max_m)
    with np.errstate(invalid="ignore"):
        invalid = ~np.isfinite(d) | (d < lo * (1 - _RANGE_RTOL)) | (d > hi * (1 + _RANGE_RTOL))
    out = np.clip(d, lo, hi)
    out[invalid] = np.nan
    if no_event_mask is not None:
        out[no_event_mask] = np.nan
    return out


def depth_image(depth_m: np.ndarray, hdr: Header) -> Image:
    """32FC1 little-endian image, ``step = 4 * width``."""
    d = np.ascontiguousarray(depth_m, dtype="<f4")
    height, width = d.shape
    return Image(
        header=hdr,
        height=height,
        width=width,
        encoding=DEPTH_ENCODING,
        is_bigendian=0,
        step=4 * width,
        data=d.tobytes(),
    )


def colorize_log_depth(log_depth: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """(H, W) normalised log depth in [0, 1] -> (H, W, 3) uint8 turbo colours, near = red, far = blue.

    The range is fixed (log depth 0..1 = D_min..D_max), not per-frame min-max, so
    colours stay comparable over time; invalid pixels are black.
    """
    ld = np.nan_to_num(np.asarray(log_depth, dtype=np.float32), nan=1.0)
    idx = np.round((1.0 - np.clip(ld, 0.0, 1.0)) * 255.0).astype(np.intp)
    rgb = _TURBO_LUT[idx]
    if valid is not None:
        rgb[~valid] = 0
    return rgb


def rgb_image(rgb: np.ndarray, hdr: Header) -> Image:
    height, width, _ = rgb.shape
    return Image(
        header=hdr,
        height=height,
        width=width,
        encoding="rgb8",
        is_bigendian=0,
        step=3 * width,
        data=np.ascontiguousarray(rgb, dtype=np.uint8).tobytes(),
    )

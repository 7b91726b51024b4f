"""NaN-aware bilinear resampling of (..., H, W) maps between two pixel grids of one camera."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["axis_taps", "resample_nan_aware"]


@lru_cache(maxsize=64)
def axis_taps(n_out: int, n_in: int, scale: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bilinear taps along one axis: output pixel ``i`` reads input coordinate ``(i + 0.5) * scale - 0.5``.

    Pixel centres map onto pixel centres (the convention of ``Camera.scaled``); the
    coordinate is clamped to the input, so borders repeat the edge pixel.  Returns
    ``(i0, i1, w1)`` with ``value = (1 - w1) * in[i0] + w1 * in[i1]``.
    """
    coord = np.clip((np.arange(n_out, dtype=np.float64) + 0.5) * scale - 0.5, 0.0, n_in - 1)
    i0 = np.floor(coord).astype(np.intp)
    w1 = coord - i0
    i1 = np.minimum(i0 + 1, n_in - 1)
    for a in (i0, i1, w1):
        a.setflags(write=False)
    return i0, i1, w1


def resample_nan_aware(image: np.ndarray, out_height: int, out_width: int, scale: float) -> np.ndarray:
    """Resample ``image`` (..., H, W) to (..., out_height, out_width), float32.

    ``scale`` is input pixels per output pixel (the same on both axes: one camera,
    another focal length).  Each output is the bilinear mean of its valid (finite)
    neighbours with their weights renormalised, and NaN where none of the four is
    valid, so invalid regions neither spread nor vanish.
    """
    img = np.asarray(image, dtype=np.float32)
    h, w = img.shape[-2:]
    y0, y1, wy = axis_taps(out_height, h, float(scale))
    x0, x1, wx = axis_taps(out_width, w, float(scale))
    wy, wx = wy.astype(np.float32)[:, None], wx.astype(np.float32)[None, :]
    acc = np.zeros((*img.shape[:-2], out_height, out_width), np.float32)
    norm = np.zeros_like(acc)
    for rows, ry in ((y0, 1.0 - wy), (y1, wy)):
        block = img[..., rows, :]
        for cols, rx in ((x0, 1.0 - wx), (x1, wx)):
            values = block[..., cols]
            valid = np.isfinite(values)
            weight = np.where(valid, ry * rx, np.float32(0.0))
            acc += weight * np.where(valid, values, np.float32(0.0))
            norm += weight
    with np.errstate(invalid="ignore", divide="ignore"):
        out = acc / norm
    out[norm <= 0] = np.nan
    return out

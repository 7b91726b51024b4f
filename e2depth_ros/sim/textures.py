"""Procedural, tileable albedo textures with mip pyramids (prefiltered lookups).

Textures are square, power-of-two, periodic albedo maps in [0, 1].  Every level
of every material lives in one flat float32 buffer so that a single vectorised
gather serves pixels of all materials at once.  Trilinear (mip) lookups with a
footprint-derived level are the anti-aliasing: without them distant texture
would shimmer and fire spurious events.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MATERIALS", "TextureBank", "make_texture_bank", "value_noise_fbm"]

#: material name -> index in the bank (scene boxes refer to these indices)
MATERIALS: dict[str, int] = {
    "asphalt": 0,
    "sidewalk": 1,
    "facade_windows": 2,
    "facade_brick": 3,
    "facade_panels": 4,
    "car": 5,
    "pole": 6,
    "foliage": 7,
    "person": 8,
}


def _smooth_upsample(grid: np.ndarray, size: int) -> np.ndarray:
    """Periodic smoothstep interpolation of a (c, c) grid to (size, size)."""
    cells = grid.shape[0]
    pos = np.arange(size) * (cells / size)
    i0 = np.floor(pos).astype(np.int64)
    f = pos - i0
    f = f * f * (3.0 - 2.0 * f)
    i1 = (i0 + 1) % cells
    rows = grid[i0] * (1.0 - f)[:, None] + grid[i1] * f[:, None]
    return rows[:, i0] * (1.0 - f)[None, :] + rows[:, i1] * f[None, :]


def value_noise_fbm(
    rng: np.random.Generator, size: int, base_cells: int = 4, octaves: int = 6, persistence: float = 0.55
) -> np.ndarray:
    """Tileable fractal value noise, zero-mean, roughly unit range; (size, size) float64."""
    out = np.zeros((size, size))
    amp, total, cells = 1.0, 0.0, base_cells
    for _ in range(octaves):
        if cells > size:
            break
        out += amp * _smooth_upsample(rng.random((cells, cells)) * 2.0 - 1.0, size)
        total += amp
        amp *= persistence
        cells *= 2
    return out / total


def _grid_mask(size: int, period: int, frac: float, offset: int = 0) -> np.ndarray:
    """1-D boolean mask, True on the first ``frac`` of every ``period`` texels."""
    return ((np.arange(size) + offset) % period) < max(1, round(period * frac))


def _asphalt(rng: np.random.Generator, s: int) -> np.ndarray:
    speckle = rng.random((s, s)) < 0.02
    tex = 0.2 + 0.06 * value_noise_fbm(rng, s, 4, 7) + 0.03 * value_noise_fbm(rng, s, 64, 3)
    return np.where(speckle, tex * 1.6, tex)


def _sidewalk(rng: np.random.Generator, s: int) -> np.ndarray:
    tex = 0.45 + 0.08 * value_noise_fbm(rng, s, 8, 6)
    grout = _grid_mask(s, s // 32, 0.08)
    return np.where(grout[:, None] | grout[None, :], tex * 0.6, tex)


def _facade_windows(rng: np.random.Generator, s: int) -> np.ndarray:
    base = rng.uniform(0.35, 0.75) * (1.0 + 0.2 * value_noise_fbm(rng, s, 4, 6))
    n_cols, n_rows = int(rng.choice([4, 8])), int(rng.choice([4, 8]))
    win_x = _grid_mask(s, s // n_cols, rng.uniform(0.35, 0.6), s // (4 * n_cols))
    win_y = _grid_mask(s, s // n_rows, rng.uniform(0.4, 0.6), s // (4 * n_rows))
    glass = rng.uniform(0.05, 0.2) * (1.0 + 0.5 * value_noise_fbm(rng, s, 16, 3))
    return np.where(win_y[:, None] & win_x[None, :], glass, base)


def _facade_brick(rng: np.random.Generator, s: int) -> np.ndarray:
    brick = rng.uniform(0.25, 0.5) * (1.0 + 0.25 * value_noise_fbm(rng, s, 64, 3))
    course = s // 64
    rows = np.arange(s) // course
    mortar_y = (np.arange(s) % course) == 0
    shift = np.where(rows % 2 == 0, 0, course)
    mortar_x = ((np.arange(s)[None, :] + shift[:, None]) % (2 * course)) == 0
    tex = np.where(mortar_y[:, None] | mortar_x, 0.7, brick)
    win_x = _grid_mask(s, s // 4, 0.3, s // 16)
    win_y = _grid_mask(s, s // 4, 0.45, s // 16)
    return np.where(win_y[:, None] & win_x[None, :], rng.uniform(0.05, 0.15), tex)


def _facade_panels(rng: np.random.Generator, s: int) -> np.ndarray:
    tex = rng.uniform(0.5, 0.85) * (1.0 + 0.1 * value_noise_fbm(rng, s, 4, 5))
    seam_x = _grid_mask(s, s // 8, 0.04)
    seam_y = _grid_mask(s, s // 16, 0.06)
    band = _grid_mask(s, s // 4, 0.3, s // 8)
    tex = np.where(band[:, None], tex * rng.uniform(0.2, 0.4), tex)
    return np.where(seam_x[None, :] | seam_y[:, None], tex * 0.5, tex)


def _car(rng: np.random.Generator, s: int, texels_per_m: float) -> np.ndarray:
    """Rows are metres below the roof: window band, body, dark wheels at the bottom."""
    tex = 0.8 * (1.0 + 0.05 * value_noise_fbm(rng, s, 8, 4))
    v = np.arange(s)[:, None] / texels_per_m
    tex = np.where((v > 0.12) & (v < 0.6), 0.12, tex)
    return np.where(v > 1.15, 0.05, tex)


def _pole(rng: np.random.Generator, s: int) -> np.ndarray:
    return 0.55 + 0.1 * value_noise_fbm(rng, s, 16, 4)


def _foliage(rng: np.random.Generator, s: int) -> np.ndarray:
    """Leaves: dark, high-contrast clumps at several scales (irregular silhouettes inside a canopy box)."""
    clumps = value_noise_fbm(rng, s, 16, 5, 0.7)
    return np.where(clumps > 0.1, 0.08, rng.uniform(0.2, 0.35) * (1.0 + 0.4 * value_noise_fbm(rng, s, 64, 3)))


def _person(rng: np.random.Generator, s: int, texels_per_m: float) -> np.ndarray:
    """Rows are metres below the head: skin, shirt, trousers, shoes, in random tones."""
    v = np.arange(s)[:, None] / texels_per_m
    top, bottom = rng.uniform(0.1, 0.8, 2)
    tex = np.where(v < 0.25, 0.55, np.where(v < 0.85, top, np.where(v < 1.6, bottom, 0.05)))
    return tex * (1.0 + 0.1 * value_noise_fbm(rng, s, 8, 3))


@dataclass(frozen=True, slots=True)
class TextureBank:
    """All materials and mip levels in one flat buffer.

    Attributes:
        flat: every level of every material, float32 albedo.
        offsets: (M, L) int64 start of material m, level l in ``flat``.
        size: edge of level 0 in texels (power of two).
        levels: number of mip levels (down to 1x1).
        texels_per_m: (M,) level-0 texel density, texels per metre.
    """

    flat: np.ndarray
    offsets: np.ndarray
    size: int
    levels: int
    texels_per_m: np.ndarray

    def _bilinear(self, mat: np.ndarray, u: np.ndarray, v: np.ndarray, level: np.ndarray) -> np.ndarray:
        size = (self.size >> level).astype(np.int32)
        scale = np.exp2(-level).astype(np.float32)
        x = u * scale - 0.5
        y = v * scale - 0.5
        x0 = np.floor(x)
        y0 = np.floor(y)
        fx = x - x0
        fy = y - y0
        mask = size - 1
        ix0 = x0.astype(np.int32) & mask
        iy0 = y0.astype(np.int32) & mask
        ix1 = (ix0 + 1) & mask
        row0 = self.offsets[mat, level].astype(np.int32) + iy0 * size
        row1 = row0 + (((iy0 + 1) & mask) - iy0) * size
        f = self.flat
        a, b = f.take(row0 + ix0), f.take(row0 + ix1)
        c, d = f.take(row1 + ix0), f.take(row1 + ix1)
        top = a + (b - a) * fx
        bot = c + (d - c) * fx
        return top + (bot - top) * fy

    def sample(self, mat: np.ndarray, u_m: np.ndarray, v_m: np.ndarray, footprint_m: np.ndarray) -> np.ndarray:
        """Trilinear albedo at surface coordinates (m) for a pixel footprint (m); all (K,)."""
        tpm = self.texels_per_m.astype(np.float32)[mat]
        lod = np.clip(np.log2(np.maximum(footprint_m * tpm, 1.0)), 0.0, self.levels - 1.0)
        l0 = np.minimum(lod.astype(np.int64), self.levels - 2)
        w = (lod - l0).astype(np.float32)
        u = u_m * tpm
        v = v_m * tpm
        a = self._bilinear(mat, u, v, l0)
        b = self._bilinear(mat, u, v, l0 + 1)
        return a + (b - a) * w


def _pyramid(tex: np.ndarray) -> list[np.ndarray]:
    levels = [tex.astype(np.float32)]
    while levels[-1].shape[0] > 1:
        t = levels[-1]
        levels.append(0.25 * (t[0::2, 0::2] + t[1::2, 0::2] + t[0::2, 1::2] + t[1::2, 1::2]))
    return levels


def make_texture_bank(rng: np.random.Generator, size: int = 512, tile_m: float = 16.0) -> TextureBank:
    """One randomised texture per material in ``MATERIALS``; each tile spans ``tile_m`` metres."""
    if size < 64 or size & (size - 1):
        msg = f"texture size must be a power of two >= 64, got {size}"
        raise ValueError(msg)
    tpm = size / tile_m
    makers = {
        "asphalt": lambda: _asphalt(rng, size),
        "sidewalk": lambda: _sidewalk(rng, size),
        "facade_windows": lambda: _facade_windows(rng, size),
        "facade_brick": lambda: _facade_brick(rng, size),
        "facade_panels": lambda: _facade_panels(rng, size),
        "car": lambda: _car(rng, size, tpm),
        "pole": lambda: _pole(rng, size),
        "foliage": lambda: _foliage(rng, size),
        "person": lambda: _person(rng, size, tpm),
    }
    pyramids = [_pyramid(np.clip(makers[name](), 0.02, 1.0)) for name in MATERIALS]
    levels = len(pyramids[0])
    offsets = np.zeros((len(pyramids), levels), np.int64)
    chunks, pos = [], 0
    for m, pyr in enumerate(pyramids):
        for lvl, arr in enumerate(pyr):
            offsets[m, lvl] = pos
            chunks.append(arr.ravel())
            pos += arr.size
    return TextureBank(
        flat=np.concatenate(chunks),
        offsets=offsets,
        size=size,
        levels=levels,
        texels_per_m=np.full(len(pyramids), tpm),
    )

"""Vectorised ray caster: exact optical-Z depth and prefiltered intensity.

Rays are built in the camera frame with unit optical-Z component, so the ray
parameter of a hit *is* the depth along the optical axis.  Boxes are culled to
their projected pixel bounding box before the slab test, which keeps the cost
proportional to the screen area of what is visible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from e2depth_ros.sim.scene import Camera, Scene
from e2depth_ros.sim.textures import MATERIALS

__all__ = ["GROUND", "MAX_DEPTH_M", "SKY", "Hits", "Renderer"]

SKY = -2
GROUND = -1
#: depth clip (E2Depth's D_max): finite surfaces further away read as this value
MAX_DEPTH_M = 80.0

_CORNERS = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], float)
#: the 12 box edges as corner-index pairs (corners differing in exactly one bit)
_EDGES = np.array([(a, a | (1 << k)) for a in range(8) for k in range(3) if not a & (1 << k)])


@dataclass(frozen=True, slots=True)
class Hits:
    """First hit per pixel: ``t`` optical-Z depth (m, inf for sky), ``obj`` box index or GROUND/SKY,
    ``axis`` hit-face normal axis, ``dirs`` world ray directions (H, W, 3)."""

    t: np.ndarray
    obj: np.ndarray
    axis: np.ndarray
    dirs: np.ndarray


class Renderer:
    """Renders one scene for a camera; ``supersample`` > 1 box-filters s x s samples per pixel."""

    def __init__(self, scene: Scene, camera: Camera, supersample: int = 1, near_m: float = 0.05) -> None:
        self.scene = scene
        self.camera = camera
        self.ss = int(supersample)
        self.cast_camera = camera.scaled(self.ss) if self.ss > 1 else camera
        self.near = near_m
        c = self.cast_camera
        u, v = np.meshgrid(np.arange(c.width, dtype=float), np.arange(c.height, dtype=float))
        self.rays = np.stack([(u - c.cx) / c.fx, (v - c.cy) / c.fy, np.ones_like(u)], axis=-1).astype(np.float32)
        self._native = self if self.ss == 1 else Renderer(scene, camera)

    def _box_windows(self, bmin: np.ndarray, bmax: np.ndarray, pos: np.ndarray, rot: np.ndarray):
        """Pixel windows (N, 4) = v0, v1, u0, u1 of each box's part in front of the near plane,
        and each box's nearest optical Z (N,) for occlusion culling; invisible boxes get empty windows."""
        c = self.cast_camera
        corners = bmin[:, None, :] + _CORNERS[None] * (bmax - bmin)[:, None, :]
        cam = (corners - pos) @ rot
        z = cam[..., 2]
        za, zb = z[:, _EDGES[:, 0]], z[:, _EDGES[:, 1]]
        cross = (za - self.near) * (zb - self.near) < 0
        frac = np.where(cross, (self.near - za) / np.where(cross, zb - za, 1.0), np.nan)
        pts = cam[:, _EDGES[:, 0]] + frac[..., None] * (cam[:, _EDGES[:, 1]] - cam[:, _EDGES[:, 0]])
        front = np.where((z >= self.near)[..., None], cam, np.nan)
        allp = np.concatenate([front, pts], axis=1)
        visible = ~np.isnan(allp[..., 2]).all(axis=1)
        allp = allp[visible]
        zs = allp[..., 2]
        u = c.fx * allp[..., 0] / zs + c.cx
        v = c.fy * allp[..., 1] / zs + c.cy
        win = np.zeros((len(bmin), 4))
        win[visible] = np.stack(
            [np.nanmin(v, 1) - 1, np.nanmax(v, 1) + 2, np.nanmin(u, 1) - 1, np.nanmax(u, 1) + 2], axis=1
        )
        win[:, :2] = np.clip(win[:, :2], 0, c.height)
        win[:, 2:] = np.clip(win[:, 2:], 0, c.width)
        return win.astype(np.int64), np.maximum(z.min(axis=1), self.near)

    def cast(self, pos: np.ndarray, rot: np.ndarray, t_s: float) -> Hits:
        """First hits of every ray from ``pos`` with camera->world rotation ``rot`` at time ``t_s``."""
        d = self.rays @ rot.T.astype(np.float32)
        h, w = d.shape[:2]
        tbuf = np.full((h, w), np.inf, np.float32)
        obj = np.full((h, w), SKY, np.int32)
        axis = np.ones((h, w), np.int8)
        dy = d[..., 1]
        down = dy > 1e-9
        tbuf[down] = np.float32(self.scene.ground_y - pos[1]) / dy[down]
        obj[down] = GROUND
        bmin, bmax = self.scene.boxes_at(t_s)
        if len(bmin):
            inv = [np.float32(1.0) / np.where(np.abs(d[..., k]) < 1e-9, np.float32(1e-9), d[..., k]) for k in range(3)]
            windows, zmin = self._box_windows(bmin, bmax, pos, rot)
            lo = (bmin - pos).astype(np.float32)
            hi = (bmax - pos).astype(np.float32)
            order = np.argsort(zmin, kind="stable")
            on_screen = (windows[:, 1] > windows[:, 0]) & (windows[:, 3] > windows[:, 2])
            for i in order[on_screen[order]]:
                v0, v1, u0, u1 = windows[i]
                tsub = tbuf[v0:v1, u0:u1]
                if tsub.max() < zmin[i]:
                    continue
                sl = []
                for k in range(3):
                    iv = inv[k][v0:v1, u0:u1]
                    ta, tb = lo[i, k] * iv, hi[i, k] * iv
                    sl.append((np.minimum(ta, tb), np.maximum(ta, tb)))
                tn = np.maximum(np.maximum(sl[0][0], sl[1][0]), sl[2][0])
                tf = np.minimum(np.minimum(sl[0][1], sl[1][1]), sl[2][1])
                hit = (tn <= tf) & (tn > self.near) & (tn < tsub)
                if not hit.any():
                    continue
                tn_hit = tn[hit]
                tsub[hit] = tn_hit
                obj[v0:v1, u0:u1][hit] = i
                axis[v0:v1, u0:u1][hit] = np.where(tn_hit == sl[0][0][hit], 0, np.where(tn_hit == sl[1][0][hit], 1, 2))
        return Hits(tbuf, obj, axis, d)

    def depth(self, pos: np.ndarray, rot: np.ndarray, t_s: float) -> np.ndarray:
        """(H, W) float32 optical-Z depth in m at pixel centres; NaN for sky, clipped to 80 m."""
        if self.ss > 1:
            return self._native.depth(pos, rot, t_s)
        t = self.cast(pos, rot, t_s).t
        out = np.minimum(t, MAX_DEPTH_M).astype(np.float32)
        out[~np.isfinite(t)] = np.nan
        return out

    def intensity(self, pos: np.ndarray, rot: np.ndarray, t_s: float) -> np.ndarray:
        """(H, W) float32 linear irradiance in [0, ~1] (scene gain applied)."""
        hits = self.cast(pos, rot, t_s)
        sc = self.scene
        d = hits.dirs
        norm2 = (d * d).sum(-1)
        sky = np.float32(sc.gain * sc.sky)
        img = sky * (0.7 + 0.3 * np.clip(0.5 - 2.0 * d[..., 1] / np.sqrt(norm2), 0.0, 1.0))
        sel = hits.obj != SKY
        t = hits.t[sel]
        dd = d[sel]
        o = hits.obj[sel]
        ax = hits.axis[sel].astype(np.int64)
        p = pos.astype(np.float32) + t[:, None] * dd
        ground = o == GROUND
        oi = np.where(ground, 0, o)
        if len(sc.box_min):
            local = p - sc.boxes_at(t_s)[0].astype(np.float32)[oi]
            u = np.where(ax == 0, local[:, 2], local[:, 0]) + oi.astype(np.float32) * np.float32(7.31)
            v = np.where(ax == 1, local[:, 2], local[:, 1])
            u = np.where(ground, p[:, 0], u)
            v = np.where(ground, p[:, 2], v)
            box_mat = sc.box_material[oi]
        else:
            u, v, box_mat = p[:, 0], p[:, 2], 0
        road = sc.on_road(p[:, 0], p[:, 2])
        mat = np.where(ground, np.where(road, MATERIALS["asphalt"], MATERIALS["sidewalk"]), box_mat)
        d_ax = np.where(ax == 0, dd[:, 0], np.where(ax == 1, dd[:, 1], dd[:, 2]))
        n2 = norm2[sel]
        across = t * np.sqrt(n2) / np.float32(self.cast_camera.fx)
        footprint = across * np.sqrt(n2) / np.maximum(np.abs(d_ax), np.float32(0.02))
        albedo = sc.textures.sample(mat, u, v, footprint)
        gi = np.flatnonzero(ground)
        albedo[gi] = self._lane_markings(albedo[gi], p[gi], across[gi], footprint[gi])
        if len(sc.box_min):
            albedo = np.where(ground, albedo, albedo * sc.box_gain.astype(np.float32)[oi])
        lambert = np.maximum(0.0, -np.sign(d_ax) * sc.sun.astype(np.float32)[ax])
        shade = np.float32(sc.ambient) + np.float32(1.0 - sc.ambient) * lambert
        img[sel] = np.float32(sc.gain) * albedo * shade
        if self.ss > 1:
            c = self.camera
            img = img.reshape(c.height, self.ss, c.width, self.ss).mean(axis=(1, 3))
        return img

    def _lane_markings(self, albedo: np.ndarray, p: np.ndarray, fx: np.ndarray, fz: np.ndarray) -> np.ndarray:
        """Box-filtered paint: dashed centre line and solid edge lines (footprints fx, fz in m)."""
        x, z = p[:, 0], p[:, 2]
        edge = self.scene.road_half_width - 0.3

        def overlap(c: np.ndarray, width: np.ndarray, lo: float, hi: float) -> np.ndarray:
            return np.clip(np.minimum(c + width / 2, hi) - np.maximum(c - width / 2, lo), 0.0, None) / width

        cov = overlap(x, fx, -0.075, 0.075)
        zm = np.mod(z, 10.0)
        dash = overlap(zm, fz, 0.0, 4.0) + overlap(zm, fz, 10.0, 14.0) + overlap(zm, fz, -10.0, -6.0)
        cov = cov * np.where(fz > 5.0, 0.4, np.minimum(dash, 1.0))
        edges = overlap(x, fx, edge - 0.1, edge + 0.1) + overlap(x, fx, -edge - 0.1, -edge + 0.1)
        for zc, w in zip(self.scene.cross_z.tolist(), self.scene.cross_half_width.tolist(), strict=True):
            edges = edges * (1.0 - overlap(z, fz, zc - w, zc + w))  # no kerb line across a side street
        cov += edges
        cov = np.minimum(cov, 1.0).astype(np.float32)
        return albedo * (1.0 - cov) + 0.85 * cov

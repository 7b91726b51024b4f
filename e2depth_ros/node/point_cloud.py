"""Depth image + pinhole intrinsics -> ``sensor_msgs/PointCloud2`` (``~/points``).

The unprojection is the one of depth_image_proc's ``point_cloud_xyz``: pixel ``(u, v)``
with depth ``Z`` (metres along the optical axis, REP 118) becomes
``X = (u - cx) Z / fx``, ``Y = (v - cy) Z / fy``, in the optical frame of the image
(x right, y down, z forward; REP 103).  The intrinsics are the CameraInfo ``K`` of the
depth image (the events' raw geometry); lens distortion is not undone, so the node
warns when the CameraInfo carries non-zero distortion coefficients.

Layouts, chosen per parameter as depth_image_proc users expect them:

- organised: ``height x width`` points, NaN where the depth is invalid, ``is_dense`` false;
- dropped: one row of the valid points only, ``is_dense`` true.

Fields: ``x``, ``y``, ``z`` float32, optionally ``intensity`` float32 (the pixel's
event count in the window), packed without padding, little-endian.
"""

from __future__ import annotations

import array
from dataclasses import dataclass

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from e2depth_ros.errors import ConfigError
from e2depth_ros.events.pixel_counts import pixel_event_counts

__all__ = ["Intrinsics", "Unprojector", "event_counts", "point_cloud2"]


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Pinhole intrinsics of an image of ``width`` x ``height`` px."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_k(cls, k: object, width: int, height: int) -> Intrinsics:
        """From a row-major 3x3 ``K`` (CameraInfo.k); ConfigError when the focal lengths are not positive."""
        m = np.asarray(k, dtype=np.float64).reshape(-1)
        if m.size != 9 or not np.all(np.isfinite(m)) or m[0] <= 0 or m[4] <= 0:
            msg = f"camera matrix K = {m.tolist()} has no positive focal lengths: cannot unproject"
            raise ConfigError(msg)
        return cls(float(m[0]), float(m[4]), float(m[2]), float(m[5]), int(width), int(height))


class Unprojector:
    """Vectorised unprojection with the per-column and per-row ray factors cached per intrinsics.

    The organised output is written into one buffer reused across calls (valid until the next
    call): a fresh 1 MB array per 346 x 260 frame was measured 5-10x slower than the arithmetic,
    all of it page faults.
    """

    def __init__(self) -> None:
        self._key: Intrinsics | None = None
        self._rays: tuple[np.ndarray, np.ndarray] = (np.empty(0, np.float32), np.empty(0, np.float32))
        self._out = np.empty((0, 0, 3), np.float32)

    def rays(self, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """``((u - cx) / fx`` per column ``(W,)``, ``(v - cy) / fy`` per row ``(H,))``, float32."""
        if intr != self._key:
            u = (np.arange(intr.width, dtype=np.float64) - intr.cx) / intr.fx
            v = (np.arange(intr.height, dtype=np.float64) - intr.cy) / intr.fy
            self._rays, self._key = (u.astype(np.float32), v.astype(np.float32)), intr
        return self._rays

    def points(
        self, depth_m: np.ndarray, intr: Intrinsics, intensity: np.ndarray | None = None, *, organized: bool = True
    ) -> np.ndarray:
        """(H, W, C) float32 points (organised) or (N, C) (valid points only); C = 3, or 4 with intensity."""
        depth = np.asarray(depth_m, dtype=np.float32)
        if depth.shape != (intr.height, intr.width):
            got, want = f"{depth.shape[1]}x{depth.shape[0]}", f"{intr.width}x{intr.height}"
            msg = f"depth image is {got} but the intrinsics are for {want}"
            raise ConfigError(msg)
        ru, rv = self.rays(intr)
        channels = 3 if intensity is None else 4
        if self._out.shape != (*depth.shape, channels):
            self._out = np.empty((*depth.shape, channels), dtype=np.float32)
        out = self._out
        np.multiply(ru[None, :], depth, out=out[..., 0])
        np.multiply(rv[:, None], depth, out=out[..., 1])
        out[..., 2] = depth
        if intensity is not None:
            out[..., 3] = intensity
        if organized:
            return out
        # compress along axis 0 of the flat view: measured 5-10x faster than out[mask] with a 2-D mask
        return np.compress(np.isfinite(depth).reshape(-1), out.reshape(-1, channels), axis=0)


def event_counts(x: np.ndarray, y: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W) float32 events per pixel (the cloud's intensity); events outside the image are not counted."""
    return pixel_event_counts(x, y, width, height).astype(np.float32)


_XYZ = ("x", "y", "z")


def point_cloud2(points: np.ndarray, hdr: Header, buffer: array.array | None = None) -> PointCloud2:
    """PointCloud2 of (H, W, C) organised or (N, C) unorganised float32 points (C = 3: xyz, 4: + intensity).

    ``buffer``: an ``array('B')`` to fill and use as ``data`` when it has the right size (the caller
    reuses it once the message is published; rclpy serializes in ``publish``).
    """
    pts = np.ascontiguousarray(points, dtype="<f4")
    channels = pts.shape[-1]
    names = (*_XYZ, "intensity")[:channels]
    fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, n in enumerate(names)]
    height, width = pts.shape[:2] if pts.ndim == 3 else (1, pts.shape[0])
    point_step = 4 * channels
    msg = PointCloud2(
        header=hdr,
        height=height,
        width=width,
        fields=fields,
        is_bigendian=False,
        point_step=point_step,
        row_step=point_step * width,
        is_dense=pts.ndim == 2 or bool(np.isfinite(pts[..., 2]).all()),
    )
    # one copy, straight into the message's array('B'), which the setter keeps as it is (bytes would be
    # copied twice: tobytes, then array('B', ...))
    raw = memoryview(pts).cast("B")
    if buffer is not None and len(buffer) == raw.nbytes:
        memoryview(buffer)[:] = raw
        data = buffer
    else:
        data = array.array("B")
        data.frombytes(raw)
    msg.data = data
    return msg

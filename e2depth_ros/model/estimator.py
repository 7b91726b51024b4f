"""Stateful depth estimator shared by the node, replay and evaluation."""

from __future__ import annotations

import logging
import os
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor

from e2depth_ros.depth_encoding import DepthEncoding
from e2depth_ros.errors import ConfigError
from e2depth_ros.model.backends import Backend, make_backend
from e2depth_ros.model.padding import CropParameters

if TYPE_CHECKING:
    from e2depth_ros.camera import ModelCamera
    from e2depth_ros.model.network import E2DepthNet

__all__ = ["DepthEstimator"]

log = logging.getLogger(__name__)


class DepthEstimator:
    """Runs the recurrent network window after window, carrying its state.

    Call-order contract: :meth:`step` once per voxel grid, in time order;
    :meth:`reset` at every stream discontinuity.  The state is also reset (with
    a log line) when the spatial size or batch size of the input changes.
    Padding is the official reflection pad to a multiple of ``2**num_encoders``
    and the output is cropped back to the sensor size.
    """

    def __init__(
        self,
        model: E2DepthNet,
        *,
        device: str | torch.device = "cpu",
        precision: str = "fp32",
        encoding: DepthEncoding | None = None,
        camera: ModelCamera | None = None,
    ) -> None:
        from e2depth_ros.model.precision import AUTO, resolve_precision

        self.device = _resolve_device(device)
        if precision == AUTO:  # by CPU features and device (docs of ``model.precision``)
            precision = resolve_precision(precision, self.device.type)
        #: the backend that runs
        self.precision = precision
        self.config = model.config
        self.encoding = encoding or DepthEncoding()
        #: the training camera (canonical focal length) the pipeline maps inputs into; None = unknown
        self.camera = camera
        if self.device.type == "cuda":
            torch.backends.cuda.matmul.allow_tf32 = False
            torch.backends.cudnn.allow_tf32 = False
        self._backend: Backend = make_backend(precision, model, self.device)
        self._states: list | None = None
        self._key: tuple[int, int, int] | None = None
        self._crop: CropParameters | None = None
        self._prepared: set[tuple[int, int, int, int]] = set()

    @classmethod
    def from_checkpoint(
        cls, path: str | os.PathLike, *, device: str | torch.device = "cpu", precision: str = "fp32"
    ) -> DepthEstimator:
        """Load any supported checkpoint layout (see :mod:`e2depth_ros.model.checkpoint`)."""
        from e2depth_ros.model.checkpoint import load_checkpoint

        loaded = load_checkpoint(path)
        return cls(loaded.model, device=device, precision=precision, encoding=loaded.encoding, camera=loaded.camera)

    @property
    def num_bins(self) -> int:
        return self.config.num_bins

    @property
    def has_state(self) -> bool:
        """True once a step has run since the last reset."""
        return self._states is not None

    def reset(self) -> None:
        """Forget the recurrent state: the next step starts from zeros, like a fresh run."""
        self._states = None

    def warmup(self, height: int, width: int, batch: int = 1, steps: int = 2) -> None:
        """Run ``steps`` throw-away steps at this size so compilation/allocation never stalls real windows.

        Leaves the estimator reset.
        """
        crop = CropParameters(height, width, self.config.num_encoders)
        self._prepare((batch, self.num_bins, crop.padded_height, crop.padded_width))
        rng = np.random.default_rng(0)
        voxel = rng.standard_normal((batch, self.num_bins, height, width)).astype(np.float32)
        for _ in range(steps):
            self.step(voxel)
        self.reset()

    def calibrate(self, voxels: np.ndarray | Tensor) -> None:
        """Fit the path's data-dependent settings (``int8-all-compile`` scales) to real windows, in time order.

        ``voxels`` is (T, B, H, W) or (T, N, B, H, W).  Call before :meth:`warmup`
        (else synthetic windows are used there) or any time later; other
        precisions ignore it.  The recurrent state is left untouched.
        """
        x = voxels if isinstance(voxels, Tensor) else torch.from_numpy(np.asarray(voxels))
        if x.ndim == 4:
            x = x.unsqueeze(1)
        if x.ndim != 5 or x.shape[0] == 0:
            msg = f"calibration voxels must be (T, B, H, W) or (T, N, B, H, W), got {tuple(x.shape)}"
            raise ConfigError(msg)
        windows = [self._as_tensor(window) for window in x]
        crop = CropParameters(windows[0].shape[-2], windows[0].shape[-1], self.config.num_encoders)
        self._backend.calibrate(torch.stack([crop.pad(window) for window in windows]))

    def step(self, voxel: np.ndarray | Tensor) -> tuple[np.ndarray, np.ndarray]:
        """One window: voxel (B, H, W) or (N, B, H, W) -> (log_depth, depth_m), (H, W) or (N, H, W) float32.

        ``log_depth`` is the network's normalised log depth in (0, 1); ``depth_m``
        is metres via the estimator's :class:`DepthEncoding`.
        """
        x = self._as_tensor(voxel)
        batched = x.ndim == 4
        if not batched:
            x = x.unsqueeze(0)
        n, _, h, w = x.shape
        if self._key != (n, h, w):
            if self._states is not None:
                log.info("input (N, H, W) changed from %s to %s: resetting the recurrent state", self._key, (n, h, w))
            self._states = None
            self._key = (n, h, w)
            self._crop = CropParameters(h, w, self.config.num_encoders)
        crop = self._crop
        padded = crop.pad(x)
        self._prepare(tuple(padded.shape))
        out, self._states = self._backend(padded, self._states)
        log_depth = crop.crop_back(out[:, 0]).numpy()
        log_depth = np.ascontiguousarray(log_depth, dtype=np.float32)
        depth_m = self.encoding.to_metric(log_depth).astype(np.float32, copy=False)
        if not batched:
            return log_depth[0], depth_m[0]
        return log_depth, depth_m

    def _prepare(self, shape: tuple[int, int, int, int]) -> None:
        if shape not in self._prepared:
            self._backend.prepare(shape)
            self._prepared.add(shape)

    def _as_tensor(self, voxel: np.ndarray | Tensor) -> Tensor:
        x = voxel if isinstance(voxel, Tensor) else torch.from_numpy(np.asarray(voxel))
        if x.ndim not in (3, 4) or x.shape[-3] != self.num_bins:
            msg = f"voxel grid must be (B, H, W) or (N, B, H, W) with B = {self.num_bins} bins, got {tuple(x.shape)}"
            raise ConfigError(msg)
        x = x.detach().to("cpu", torch.float32)
        # A finite sum proves every value finite in one cheap pass (the full check cost ~1 ms a
        # window at 346x260); only a non-finite sum, e.g. an overflow, needs the element-wise check.
        if not bool(torch.isfinite(x.sum())) and not bool(torch.isfinite(x).all()):
            msg = "voxel grid contains NaN or infinite values"
            raise ConfigError(msg)
        return x


def _resolve_device(device: str | torch.device) -> torch.device:
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as err:
        msg = f"unknown device {device!r}"
        raise ConfigError(msg) from err
    if dev.type == "cuda" and not torch.cuda.is_available():
        msg = f"device {device!r} requested but CUDA is not available"
        raise ConfigError(msg)
    if dev.type not in ("cpu", "cuda"):
        msg = f"device {device!r} is not supported (cpu or cuda)"
        raise ConfigError(msg)
    return dev

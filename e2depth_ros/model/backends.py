"""Precision paths: how one padded network step is executed.

Every backend maps a padded fp32 voxel tensor (N, B, H_pad, W_pad) and its own
opaque recurrent state to an fp32 log-depth tensor (N, 1, H_pad, W_pad) on the
CPU plus the new state.  ``fp32`` is the reference (equal to the official code);
the others trade a bounded accuracy loss for speed and are measured against it
by ``e2depth bench``.
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Callable

import torch
from torch import Tensor

from e2depth_ros.errors import ConfigError
from e2depth_ros.model.network import E2DepthNet

__all__ = ["BACKENDS", "Backend", "EagerBackend", "make_backend"]

log = logging.getLogger(__name__)


class Backend:
    """One way of running the network; subclasses set up weights once in ``__init__``."""

    name = "base"

    def __call__(self, x: Tensor, states: list | None) -> tuple[Tensor, list]:
        raise NotImplementedError

    def prepare(self, shape: tuple[int, int, int, int]) -> None:
        """Do shape-dependent one-off work (compilation, export) for (N, B, H_pad, W_pad)."""


class EagerBackend(Backend):
    """Plain PyTorch eager execution in ``dtype`` (fp32 reference, or bf16/fp16 weights + channels_last)."""

    def __init__(self, model: E2DepthNet, *, device: torch.device, dtype: torch.dtype, channels_last: bool) -> None:
        self.name = {torch.float32: "fp32", torch.bfloat16: "bf16", torch.float16: "fp16"}[dtype]
        self.device = device
        self.dtype = dtype
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format
        net = copy.deepcopy(model).eval().to(device=device, dtype=dtype)
        self.model = net.to(memory_format=self.memory_format)

    def __call__(self, x: Tensor, states: list | None) -> tuple[Tensor, list]:
        x = x.to(device=self.device, dtype=self.dtype).contiguous(memory_format=self.memory_format)
        with torch.inference_mode():
            out, new_states = self.model(x, states)
        return out.float().cpu(), new_states


def _eager(dtype: torch.dtype, channels_last: bool) -> Callable[[E2DepthNet, torch.device], Backend]:
    def build(model: E2DepthNet, device: torch.device) -> Backend:
        return EagerBackend(model, device=device, dtype=dtype, channels_last=channels_last)

    return build


#: precision name -> builder(model, device); CPU-only / CUDA-only paths check the device.
BACKENDS: dict[str, Callable[[E2DepthNet, torch.device], Backend]] = {
    "fp32": _eager(torch.float32, channels_last=False),
    "bf16": _eager(torch.bfloat16, channels_last=True),
    "fp16": _eager(torch.float16, channels_last=True),
}


def make_backend(precision: str, model: E2DepthNet, device: torch.device) -> Backend:
    """Build the backend for ``precision`` on ``device``; unknown or unavailable combinations raise ConfigError."""
    if precision not in BACKENDS:
        msg = f"unknown precision {precision!r}; choose one of {sorted(BACKENDS)}"
        raise ConfigError(msg)
    if precision == "fp16" and device.type != "cuda":
        msg = f"precision 'fp16' needs a CUDA device, got {device}"
        raise ConfigError(msg)
    return BACKENDS[precision](model, device)

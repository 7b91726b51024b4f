"""Static int8 calibration: every inner convolution of :class:`FastE2DepthNet` in int8 (AMX-INT8).

oneDNN's int8 convolutions run at about twice the bf16 rate here, but a
dynamic per-window scale costs a reduction pass over every conv input, which
ate most of that gain.  A fixed scale per conv input lets inductor quantise
inside the producer's loop instead.  The scales come from the input range
seen over a short stateful run on calibration windows, times ``margin`` so that
moderately brighter scenes do not saturate; values beyond saturate.  Inputs that
were never negative (after a ReLU) get zero point 0 and all 256 levels; signed
ones (the gates' ``cat([x, h])``) get zero point 128.

The head (5 input channels: int8 is no faster there), the last decoder and the
fp32 prediction layer stay float, and the backend gives the ConvLSTM gates
dynamic scales (:func:`~e2depth_ros.model.fast.quantize_gates`) before
calibrating the rest.  On the former shipped ``e2depth_sim_small`` model over 59
simulated windows (eager, median relative depth difference to fp32) static
scales everywhere gave 1.29 %; the gates alone static cost 0.4-0.5 % each and
the last decoder 0.4 %; this mix gives 0.71 % at the same speed.
"""

from __future__ import annotations

import logging

import numpy as np
import torch
from torch import Tensor, nn

from e2depth_ros.model.fast import FastE2DepthNet, StaticInt8Conv2d

__all__ = [
    "KEEP_FLOAT",
    "MARGIN",
    "calibrate_input_ranges",
    "calibration_windows",
    "quantize_convs",
    "set_input_ranges",
]

log = logging.getLogger(__name__)

#: top-level blocks of ``UNetRecurrent`` whose convolutions stay float.
KEEP_FLOAT = ("head", "pred")
#: headroom over the calibrated range
MARGIN = 2.0


def calibration_windows(shape: tuple[int, int, int, int], steps: int = 6, seed: int = 0) -> Tensor:
    """Synthetic normalised voxel grids (T, N, B, H, W): sparse N(0, 1) events at 5-40% density.

    Stand-ins for real windows when none are given; the density sweep covers
    quiet and busy scenes, so the ranges are not tuned to one event rate.
    """
    rng = np.random.default_rng(seed)
    grid = rng.standard_normal((steps, *shape)).astype(np.float32)
    density = np.linspace(0.05, 0.4, steps, dtype=np.float32)[:, None, None, None, None]
    grid[rng.random(grid.shape, dtype=np.float32) > density] = 0.0
    return torch.from_numpy(grid)


def _targets(net: FastE2DepthNet) -> dict[str, nn.Module]:
    """Convs to run in int8, by name under ``unetrecurrent`` (already quantised ones included).

    Skips :data:`KEEP_FLOAT` and the last (full-resolution) decoder, and any
    conv already swapped for a dynamic :class:`~e2depth_ros.model.fast.Int8Conv2d`.
    """
    unet = net.unetrecurrent
    keep = {*KEEP_FLOAT, f"decoders.{len(unet.decoders) - 1}"}
    out = {}
    for name, module in unet.named_modules():
        if name.split(".")[0] in keep or ".".join(name.split(".")[:2]) in keep:
            continue
        if isinstance(module, StaticInt8Conv2d) or type(module) is nn.Conv2d:
            out[name] = module
    return out


def calibrate_input_ranges(net: FastE2DepthNet, windows: Tensor) -> dict[str, tuple[float, float]]:
    """(min, max) input of each target conv over a stateful run of ``net`` on padded ``windows`` (T, N, B, H, W)."""
    ranges: dict[str, tuple[float, float]] = {}
    hooks = []
    for name, module in _targets(net).items():
        ranges[name] = (0.0, 0.0)

        def record(_module: nn.Module, args: tuple, name: str = name) -> None:
            lo, hi = torch.aminmax(args[0])
            ranges[name] = (min(ranges[name][0], float(lo)), max(ranges[name][1], float(hi)))

        hooks.append(module.register_forward_pre_hook(record))
    dtype = next(net.unetrecurrent.head.parameters()).dtype
    try:
        states = None
        with torch.inference_mode():
            for window in windows:
                x = window.to(dtype=dtype).contiguous(memory_format=torch.channels_last)
                _, states = net(x, states)
    finally:
        for hook in hooks:
            hook.remove()
    return ranges


def _scale(value_range: tuple[float, float], zero_point: int, margin: float) -> float:
    lo, hi = value_range
    levels = 255.0 if zero_point == 0 else 127.0
    return max(max(-lo, hi) * margin, 1e-6) / levels


def quantize_convs(
    net: FastE2DepthNet, ranges: dict[str, tuple[float, float]], margin: float = MARGIN
) -> FastE2DepthNet:
    """Replace each float target conv named in ``ranges`` by :class:`StaticInt8Conv2d`, in place (CPU only)."""
    swapped = 0
    for name, module in list(net.unetrecurrent.named_modules()):
        for child_name, child in list(module.named_children()):
            full = f"{name}.{child_name}" if name else child_name
            if type(child) is nn.Conv2d and full in ranges:
                zero_point = 0 if ranges[full][0] >= 0.0 else 128
                scale = _scale(ranges[full], zero_point, margin)
                setattr(module, child_name, StaticInt8Conv2d(child, scale, zero_point))
                swapped += 1
    log.debug("int8: %d convolutions quantised with static input scales", swapped)
    return net


def set_input_ranges(net: FastE2DepthNet, ranges: dict[str, tuple[float, float]], margin: float = MARGIN) -> None:
    """Update the scales of already quantised convs in place (a compiled graph picks them up: they are inputs).

    The zero points are packed with the weights and stay; a negative minimum
    for a zero-point-0 input just saturates at 0.
    """
    for name, module in _targets(net).items():
        if isinstance(module, StaticInt8Conv2d) and name in ranges:
            module.scale.fill_(_scale(ranges[name], module.zero_point, margin))

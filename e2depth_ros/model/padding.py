"""Padding to a multiple of 2^num_encoders, exactly as the official ``CropParameters``.

The UNet's skip sums need H and W divisible by ``2**num_encoders``.  The official
inference reflection-pads (although its comments say "zero padding") with the
split (left, right, top, bottom) = (ceil(d/2), floor(d/2), ceil(d/2), floor(d/2)),
d = padded - size, and centre-crops the output back; e.g. 346x260 -> 352x264,
pads 3/3 and 2/2, crop ``[2:262, 3:349]``.  Training and inference share this.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch.nn.functional as F  # noqa: N812
from torch import Tensor

from e2depth_ros.errors import ConfigError

__all__ = ["CropParameters", "pad_to_multiple"]


@dataclass(frozen=True, slots=True)
class CropParameters:
    """Pad/crop geometry for one sensor size (pixels)."""

    height: int
    width: int
    num_encoders: int = 3

    def __post_init__(self) -> None:
        multiple = 2**self.num_encoders
        for name, size in (("height", self.height), ("width", self.width)):
            if not isinstance(size, int) or size < 1:
                msg = f"{name} must be a positive number of pixels, got {size!r}"
                raise ConfigError(msg)
            pad = multiple * math.ceil(size / multiple) - size
            if math.ceil(pad / 2) >= size:
                msg = f"{name} {size} px is too small to reflection-pad to a multiple of {multiple}"
                raise ConfigError(msg)

    @property
    def padded_height(self) -> int:
        return _round_up(self.height, 2**self.num_encoders)

    @property
    def padded_width(self) -> int:
        return _round_up(self.width, 2**self.num_encoders)

    @property
    def pads(self) -> tuple[int, int, int, int]:
        """(left, right, top, bottom), the ``F.pad`` / ``ReflectionPad2d`` order."""
        dw, dh = self.padded_width - self.width, self.padded_height - self.height
        return math.ceil(dw / 2), dw // 2, math.ceil(dh / 2), dh // 2

    @property
    def crop(self) -> tuple[slice, slice]:
        """(rows, cols) of the sensor inside the padded frame (official centre crop)."""
        cy, cx = self.padded_height // 2, self.padded_width // 2
        rows = slice(cy - self.height // 2, cy + math.ceil(self.height / 2))
        cols = slice(cx - self.width // 2, cx + math.ceil(self.width / 2))
        return rows, cols

    @property
    def needs_padding(self) -> bool:
        return self.padded_height != self.height or self.padded_width != self.width

    def pad(self, x: Tensor) -> Tensor:
        """(..., H, W) -> (..., H_pad, W_pad) by reflection."""
        if not self.needs_padding:
            return x
        return F.pad(x, self.pads, mode="reflect")

    def crop_back(self, y: Tensor) -> Tensor:
        """(..., H_pad, W_pad) -> (..., H, W), the inverse of :meth:`pad`."""
        if not self.needs_padding:
            return y
        rows, cols = self.crop
        return y[..., rows, cols]


def pad_to_multiple(x: Tensor, num_encoders: int = 3) -> tuple[Tensor, CropParameters]:
    """Reflection-pad (N, C, H, W) to the network's multiple; returns the geometry to crop back."""
    params = CropParameters(int(x.shape[-2]), int(x.shape[-1]), num_encoders)
    return params.pad(x), params


def _round_up(size: int, multiple: int) -> int:
    return multiple * math.ceil(size / multiple)

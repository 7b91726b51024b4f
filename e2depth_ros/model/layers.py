"""Building blocks of the recurrent UNet, attribute names identical to the official ``submodules.py``.

Attribute names (``conv2d``, ``norm_layer``, ``Gates``, ``conv1``/``bn1`` ...) are
part of the checkpoint format: an official state dict loads with ``strict=True``.
Every block is a pure function of its inputs and state; there is no hidden
state cache (the official ConvLSTM keeps an unbounded dict of zero tensors).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

__all__ = [
    "ConvGRU",
    "ConvLSTM",
    "ConvLayer",
    "RecurrentConvLayer",
    "ResidualBlock",
    "TransposedConvLayer",
    "UpsampleConvLayer",
]


def _zero_state(x: Tensor, channels: int) -> Tensor:
    """Zeros shaped like ``x`` with ``channels`` channels, in ``x``'s memory format and dtype.

    Keeping the memory format matters: an NCHW zero state would turn every later
    tensor of a channels-last model back to NCHW (slow oneDNN paths).
    """
    if x.shape[1] == channels:
        return torch.zeros_like(x)
    return x.new_zeros((x.shape[0], channels, *x.shape[2:]))


class _NormActivation(nn.Module):
    """Shared tail of the official conv layers: optional BN/IN (``norm_layer``), then optional ReLU."""

    relu = True

    def _attach_norm(self, norm: str, channels: int) -> None:
        if norm == "BN":
            self.norm_layer = nn.BatchNorm2d(channels)
        elif norm == "IN":
            self.norm_layer = nn.InstanceNorm2d(channels, track_running_stats=True)

    def _finish(self, out: Tensor) -> Tensor:
        if hasattr(self, "norm_layer"):
            out = self.norm_layer(out)
        return torch.relu(out) if self.relu else out


class ConvLayer(_NormActivation):
    """Conv2d -> optional norm -> optional ReLU (official ``ConvLayer``)."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int,
        stride: int = 1,
        padding: int = 0,
        *,
        relu: bool = True,
        norm: str = "none",
    ) -> None:
        super().__init__()
        self.conv2d = nn.Conv2d(in_channels, out_channels, kernel_size, stride, padding, bias=norm != "BN")
        self.relu = relu
        self._attach_norm(norm, out_channels)

    def forward(self, x: Tensor) -> Tensor:
        return self._finish(self.conv2d(x))


class UpsampleConvLayer(ConvLayer):
    """Bilinear x2 upsampling (``align_corners=False``) then :class:`ConvLayer` (official decoder)."""

    def forward(self, x: Tensor) -> Tensor:
        return super().forward(F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False))


class TransposedConvLayer(_NormActivation):
    """ConvTranspose2d stride 2 -> optional norm -> ReLU (official decoder with ``use_upsample_conv=False``)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, padding: int = 0, *, norm: str = "none"):
        super().__init__()
        self.transposed_conv2d = nn.ConvTranspose2d(
            in_channels, out_channels, kernel_size, stride=2, padding=padding, output_padding=1, bias=norm != "BN"
        )
        self._attach_norm(norm, out_channels)

    def forward(self, x: Tensor) -> Tensor:
        return self._finish(self.transposed_conv2d(x))


class ResidualBlock(nn.Module):
    """conv3 -> (norm) -> ReLU -> conv3 -> (norm) -> + x -> ReLU (official ``ResidualBlock``)."""

    def __init__(self, channels: int, *, norm: str = "none") -> None:
        super().__init__()
        bias = norm != "BN"
        self.conv1 = nn.Conv2d(channels, channels, kernel_size=3, stride=1, padding=1, bias=bias)
        self.conv2 = nn.Conv2d(channels, channels, kernel_size=3, stride=1, padding=1, bias=bias)
        if norm == "BN":
            self.bn1, self.bn2 = nn.BatchNorm2d(channels), nn.BatchNorm2d(channels)
        elif norm == "IN":
            self.bn1, self.bn2 = nn.InstanceNorm2d(channels), nn.InstanceNorm2d(channels)

    def forward(self, x: Tensor) -> Tensor:
        out = self.conv1(x)
        if hasattr(self, "bn1"):
            out = self.bn1(out)
        out = torch.relu(out)
        out = self.conv2(out)
        if hasattr(self, "bn2"):
            out = self.bn2(out)
        return torch.relu(out + x)


class ConvLSTM(nn.Module):
    """Convolutional LSTM without peepholes; one ``Gates`` conv on ``cat([x, h])``.

    Gate channel blocks are ordered [input | forget | output | cell], input
    columns [x | h], as in the official code.  ``state`` is ``(h, c)``, both
    (N, hidden, H, W); ``None`` means zeros.
    """

    def __init__(self, input_size: int, hidden_size: int, kernel_size: int = 3) -> None:
        super().__init__()
        self.input_size = input_size
        self.hidden_size = hidden_size
        self.Gates = nn.Conv2d(input_size + hidden_size, 4 * hidden_size, kernel_size, padding=kernel_size // 2)

    def forward(self, x: Tensor, state: tuple[Tensor, Tensor] | None) -> tuple[Tensor, Tensor]:
        if state is None:
            zeros = _zero_state(x, self.hidden_size)
            state = (zeros, zeros)
        prev_h, prev_c = state
        gates = self.Gates(torch.cat((x, prev_h), 1))
        in_gate, forget_gate, out_gate, cell_gate = gates.chunk(4, 1)
        cell = torch.sigmoid(forget_gate) * prev_c + torch.sigmoid(in_gate) * torch.tanh(cell_gate)
        hidden = torch.sigmoid(out_gate) * torch.tanh(cell)
        return hidden, cell


class ConvGRU(nn.Module):
    """Convolutional GRU (official ``ConvGRU``, orthogonal init); ``state`` is ``h`` or ``None``."""

    def __init__(self, input_size: int, hidden_size: int, kernel_size: int = 3) -> None:
        super().__init__()
        self.hidden_size = hidden_size
        padding = kernel_size // 2
        self.reset_gate = nn.Conv2d(input_size + hidden_size, hidden_size, kernel_size, padding=padding)
        self.update_gate = nn.Conv2d(input_size + hidden_size, hidden_size, kernel_size, padding=padding)
        self.out_gate = nn.Conv2d(input_size + hidden_size, hidden_size, kernel_size, padding=padding)
        for conv in (self.reset_gate, self.update_gate, self.out_gate):
            nn.init.orthogonal_(conv.weight)
            nn.init.constant_(conv.bias, 0.0)

    def forward(self, x: Tensor, state: Tensor | None) -> Tensor:
        if state is None:
            state = _zero_state(x, self.hidden_size)
        stacked = torch.cat((x, state), 1)
        update = torch.sigmoid(self.update_gate(stacked))
        reset = torch.sigmoid(self.reset_gate(stacked))
        candidate = torch.tanh(self.out_gate(torch.cat((x, state * reset), 1)))
        return state * (1 - update) + candidate * update


class RecurrentConvLayer(nn.Module):
    """Strided :class:`ConvLayer` then a ConvLSTM/ConvGRU; returns (output, new state).

    The output (and the UNet skip) is the hidden state ``h``, with no activation.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 5,
        stride: int = 2,
        padding: int = 2,
        *,
        recurrent_block_type: str = "convlstm",
        norm: str = "none",
    ) -> None:
        super().__init__()
        self.recurrent_block_type = recurrent_block_type
        self.conv = ConvLayer(in_channels, out_channels, kernel_size, stride, padding, norm=norm)
        block = ConvLSTM if recurrent_block_type == "convlstm" else ConvGRU
        self.recurrent_block = block(out_channels, out_channels, kernel_size=3)

    def forward(self, x: Tensor, state: object) -> tuple[Tensor, object]:
        new_state = self.recurrent_block(self.conv(x), state)
        out = new_state[0] if self.recurrent_block_type == "convlstm" else new_state
        return out, new_state

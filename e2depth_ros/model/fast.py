"""Inference-only twin of the network for the compiled fast path.

Built from a reference :class:`E2DepthNet` (weights shared by copy, never trained).
The ConvLSTM's gate nonlinearities and cell update are written as one
expression so that inductor fuses them into a single pass over the gate
tensor, and the cell state is kept in fp32 even with bf16 weights (``fp32_cell``;
off for the eager path, where unfused fp32 elementwise ops cost more than they
save), so that rounding does not accumulate in the state over many windows (with
``fp32_cell`` tanh is also written through sigmoid, which compiles to faster CPU
loops).  The 1x1
prediction conv and the sigmoid also stay fp32 (they cost nothing): a bf16
output would quantise log depth in steps of 2^-8, i.e. up to 0.7% of the
metric depth near 80 m.  Every other block is the reference module.

:func:`quantize_gates` optionally swaps the ConvLSTM gate convolutions (half of
the network's multiply-adds) for oneDNN int8 ones (AMX-INT8 / VNNI): weights
int8 per output channel, the ``cat([x, h])`` input quantised per tensor and per
step (dynamic scale = max |value| / 127, zero point 128), output bf16.
:class:`StaticInt8Conv2d` is the strided, statically calibrated variant used by
:mod:`e2depth_ros.model.calibration` to put every inner convolution in int8.
"""

from __future__ import annotations

import copy
import weakref

import torch
from torch import Tensor, nn

from e2depth_ros.model.layers import ConvLSTM
from e2depth_ros.model.network import E2DepthNet

__all__ = [
    "FastConvLSTM",
    "FastE2DepthNet",
    "Fp32Prediction",
    "Int8Conv2d",
    "StaticInt8Conv2d",
    "int8_available",
    "quantize_gates",
]


class FastConvLSTM(nn.Module):
    """:class:`ConvLSTM` with a fused gate expression; the cell state is fp32 when ``fp32_cell``."""

    def __init__(self, block: ConvLSTM, *, fp32_cell: bool = True) -> None:
        super().__init__()
        self.hidden_size = block.hidden_size
        self.fp32_cell = fp32_cell
        self.Gates = block.Gates

    def forward(self, x: Tensor, state: tuple[Tensor, Tensor] | None) -> tuple[Tensor, Tensor]:
        cell_dtype = torch.float32 if self.fp32_cell else x.dtype
        if state is None:
            prev_h = torch.zeros_like(x)
            prev_c = torch.zeros_like(x, dtype=cell_dtype)
        else:
            prev_h, prev_c = state
        if isinstance(self.Gates, Int8Conv2d):
            gates = self.Gates.forward_cat((x, prev_h)).to(cell_dtype)
        else:
            gates = self.Gates(torch.cat((x, prev_h), 1)).to(cell_dtype)
        in_gate, forget_gate, out_gate, cell_gate = gates.chunk(4, 1)
        tanh = _tanh_by_sigmoid if self.fp32_cell else torch.tanh
        cell = torch.sigmoid(forget_gate) * prev_c + torch.sigmoid(in_gate) * tanh(cell_gate)
        hidden = (torch.sigmoid(out_gate) * tanh(cell)).to(x.dtype)
        return hidden, cell


def _tanh_by_sigmoid(x: Tensor) -> Tensor:
    """tanh(x) = 2 sigmoid(2x) - 1: one exp and a division, which inductor's CPU loops run
    1.8x faster than its vectorised tanh (4.0 vs 7.2 ms for the largest cell update); error ~1e-7."""
    return 2.0 * torch.sigmoid(2.0 * x) - 1.0


class Fp32Prediction(nn.Module):
    """Runs the wrapped prediction layer in its own (fp32) dtype whatever the input dtype."""

    def __init__(self, layer: nn.Module) -> None:
        super().__init__()
        self.layer = layer

    def forward(self, x: Tensor) -> Tensor:
        return self.layer(x.float())


class FastE2DepthNet(nn.Module):
    """Inference-only twin of :class:`E2DepthNet` (same inputs, outputs and state layout)."""

    def __init__(self, model: E2DepthNet, *, fp32_cell: bool = True) -> None:
        super().__init__()
        self.config = model.config
        unet = copy.deepcopy(model.unetrecurrent).eval()
        for encoder in unet.encoders:
            if isinstance(encoder.recurrent_block, ConvLSTM):
                encoder.recurrent_block = FastConvLSTM(encoder.recurrent_block, fp32_cell=fp32_cell)
        unet.pred = Fp32Prediction(unet.pred)
        for p in unet.parameters():
            p.requires_grad_(False)
        self.unetrecurrent = unet

    def cast(self, dtype: torch.dtype, device: torch.device | str = "cpu") -> FastE2DepthNet:
        """Move to ``device``, cast weights to ``dtype`` (prediction layer stays fp32), channels-last."""
        self.to(device=device, dtype=dtype).to(memory_format=torch.channels_last)
        self.unetrecurrent.pred.float()
        return self

    def forward(self, x: Tensor, states: list | None = None) -> tuple[Tensor, list]:
        return self.unetrecurrent(x, states)


#: packed oneDNN weights by id: (packed, weight scales, weight zero points, bias, stride, padding, kernel size,
#: input zero point).
_PACKED: dict[int, tuple[Tensor, Tensor, Tensor, Tensor, list[int], list[int], int, int]] = {}


@torch.library.custom_op("e2depth::int8_conv2d", mutates_args=())
def _int8_conv2d(qx: Tensor, scale: Tensor, key: int, out_channels: int) -> Tensor:
    """Conv of the uint8 input ``qx`` (``scale``, the packed zero point) with the packed ``_PACKED[key]``."""
    packed, weight_scale, weight_zero_point, bias, stride, padding, _, zero_point = _PACKED[key]
    return torch.ops.onednn.qconv2d_pointwise.tensor(
        qx, scale, torch.tensor(zero_point), packed, weight_scale, weight_zero_point, bias,
        stride, padding, [1, 1], 1, 1.0, 0, torch.bfloat16, "none", [], "",
    )  # fmt: skip


@_int8_conv2d.register_fake
def _(qx: Tensor, scale: Tensor, key: int, out_channels: int) -> Tensor:
    _, _, _, _, stride, padding, kernel, _ = _PACKED[key]
    n, _, h, w = qx.shape
    out_h = (h + 2 * padding[0] - kernel) // stride[0] + 1
    out_w = (w + 2 * padding[1] - kernel) // stride[1] + 1
    return qx.new_empty((n, out_channels, out_h, out_w), dtype=torch.bfloat16).contiguous(
        memory_format=torch.channels_last
    )


class Int8Conv2d(nn.Module):
    """Inference-only int8 twin of a stride-1 "same" ``nn.Conv2d`` through ``torch.ops.onednn`` (CPU only).

    Weights are int8 per output channel; the input is quantised per call with
    scale max |x| / 127 and zero point 128; the output is bf16.  The packed
    weight is an opaque oneDNN tensor that cannot be copied or traced, so it
    lives in a module-level table and the compiled graph sees a custom op.
    ``zero_point`` is packed with the weight; the dynamic scale assumes 128
    (signed input), only :class:`StaticInt8Conv2d` uses 0.
    """

    strided = False

    def __init__(self, conv: nn.Conv2d, zero_point: int = 128) -> None:
        super().__init__()
        square = conv.kernel_size[0] == conv.kernel_size[1] and conv.padding[0] == conv.padding[1]
        same = conv.kernel_size[0] == 2 * conv.padding[0] + 1
        stride_ok = conv.stride[0] == conv.stride[1] if self.strided else conv.stride == (1, 1)
        if not (square and same and stride_ok) or conv.dilation != (1, 1) or conv.groups != 1 or conv.bias is None:
            what = "equal strides" if self.strided else "stride 1"
            msg = f"int8 conv supports {what}, dilation 1, one group, 'same' padding, with bias"
            raise ValueError(msg)
        weight = conv.weight.detach().float().cpu()
        scale = (weight.abs().amax(dim=(1, 2, 3)) / 127.0).clamp_min(1e-12)
        qweight = torch.round(weight / scale[:, None, None, None]).clamp(-127, 127).to(torch.int8)
        stride, padding = list(conv.stride), list(conv.padding)
        qweight = qweight.contiguous(memory_format=torch.channels_last)
        packed = torch.ops.onednn.qconv_prepack(qweight, scale, 1.0, zero_point, stride, padding, [1, 1], 1, None)
        bias = conv.bias.detach().float().cpu()
        self.out_channels = conv.out_channels
        self.key = id(self)
        self.zero_point = zero_point
        zero_points = torch.zeros(conv.out_channels, dtype=torch.int64)
        _PACKED[self.key] = (packed, scale, zero_points, bias, stride, padding, conv.kernel_size[0], zero_point)
        weakref.finalize(self, _PACKED.pop, self.key, None)

    def input_scale(self, parts: tuple[Tensor, ...]) -> Tensor:
        """Dynamic per-tensor scale of this call's input (the concatenation of ``parts``)."""
        amax = parts[0].abs().amax() if len(parts) == 1 else torch.stack([p.abs().amax() for p in parts]).amax()
        return (amax.float() / 127.0).clamp_min(1e-8)

    def forward(self, x: Tensor) -> Tensor:
        return self.forward_cat((x,))

    def forward_cat(self, parts: tuple[Tensor, ...]) -> Tensor:
        """Conv of ``cat(parts, 1)`` with one scale for all parts.

        Each part is quantised on its own and the uint8 parts are concatenated,
        so a compiler writes them straight from their producers' loops into the
        uint8 buffer instead of first materialising a float concatenation.
        Quantisation stays outside the custom op for the same reason.
        """
        scale = self.input_scale(parts)
        zp = self.zero_point
        quantized = [(torch.round(part.float() / scale) + zp).clamp(0, 255).to(torch.uint8) for part in parts]
        qx = quantized[0] if len(quantized) == 1 else torch.cat(quantized, 1)
        return _int8_conv2d(qx.contiguous(memory_format=torch.channels_last), scale, self.key, self.out_channels)


class StaticInt8Conv2d(Int8Conv2d):
    """:class:`Int8Conv2d` with any equal stride and a fixed, calibrated input scale.

    A fixed scale needs no reduction over the input, so the compiled graph
    quantises inside the producer's loop (one pass, uint8 out); values beyond
    the calibrated range saturate.  ``zero_point`` 0 suits inputs that are never
    negative (after a ReLU): all 256 levels then cover [0, 255 * scale].
    """

    strided = True

    def __init__(self, conv: nn.Conv2d, input_scale: float, zero_point: int = 128) -> None:
        super().__init__(conv, zero_point)
        if not input_scale > 0.0:
            msg = f"input scale must be positive, got {input_scale}"
            raise ValueError(msg)
        self.register_buffer("scale", torch.tensor(float(input_scale)))

    def input_scale(self, parts: tuple[Tensor, ...]) -> Tensor:
        return self.scale


def int8_available() -> bool:
    """True where PyTorch has oneDNN int8 convolutions (x86 CPU builds)."""
    return torch.backends.mkldnn.is_available() and hasattr(torch.ops.onednn, "qconv2d_pointwise")


def quantize_gates(net: FastE2DepthNet) -> FastE2DepthNet:
    """Replace every ConvLSTM ``Gates`` conv of ``net`` (on the CPU) by :class:`Int8Conv2d`, in place."""
    for encoder in net.unetrecurrent.encoders:
        block = encoder.recurrent_block
        if isinstance(block, FastConvLSTM) and isinstance(block.Gates, nn.Conv2d):
            block.Gates = Int8Conv2d(block.Gates)
    return net

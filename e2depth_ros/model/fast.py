"""Inference-only twin of the network for the compiled fast path.

Built from a reference :class:`E2DepthNet` (weights shared by copy, never trained).
The ConvLSTM's gate nonlinearities and cell update are written as one
expression so that inductor fuses them into a single pass over the gate
tensor, and the cell state is kept in fp32 even with bf16 weights (``fp32_cell``;
off for the eager path, where unfused fp32 elementwise ops cost more than they
save), so that rounding does not accumulate in the state over many windows.  The 1x1
prediction conv and the sigmoid also stay fp32 (they cost nothing): a bf16
output would quantise log depth in steps of 2^-8, i.e. up to 0.7% of the
metric depth near 80 m.  Every other block is the reference module.
"""

from __future__ import annotations

import copy

import torch
from torch import Tensor, nn

from e2depth_ros.model.layers import ConvLSTM
from e2depth_ros.model.network import E2DepthNet

__all__ = ["FastConvLSTM", "FastE2DepthNet", "Fp32Prediction"]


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
        gates = self.Gates(torch.cat((x, prev_h), 1)).to(cell_dtype)
        in_gate, forget_gate, out_gate, cell_gate = gates.chunk(4, 1)
        cell = torch.sigmoid(forget_gate) * prev_c + torch.sigmoid(in_gate) * torch.tanh(cell_gate)
        hidden = (torch.sigmoid(out_gate) * torch.tanh(cell)).to(x.dtype)
        return hidden, cell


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

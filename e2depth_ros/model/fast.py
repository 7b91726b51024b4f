"""An inference-only rewrite of the network for fast paths: same function, cheaper arithmetic.

Built from a reference :class:`E2DepthNet` (weights copied, never trained):

* Decoders: "bilinear x2 upsample -> conv k5" is rewritten as one polyphase conv
  k4 on the low-resolution input with 4x the output channels followed by a
  pixel shuffle (:class:`PolyphaseUpsampleConv`): 36% fewer multiply-adds, no
  upsampled intermediate, and a wider GEMM.  The two-pixel border where the
  upsampled image's zero padding differs from the polyphase form is corrected
  exactly by 1-D convolutions along the edges, so the result equals the
  reference up to float rounding.
* ConvLSTM: the gate nonlinearities and the cell update are written as one
  expression so a compiler fuses them into one pass; the cell state is kept in
  fp32 even when weights are bf16, so rounding does not accumulate over windows.

Everything else (head, strided encoder convs, residual blocks, prediction) is
the reference module.  Supports ConvLSTM/ConvGRU, sum/concat skips; decoders are
rewritten only for ``use_upsample_conv`` without normalisation.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from e2depth_ros.model.layers import ConvLSTM, UpsampleConvLayer
from e2depth_ros.model.network import E2DepthNet

__all__ = ["FastConvLSTM", "FastE2DepthNet", "PolyphaseUpsampleConv"]

# Phase weights of bilinear x2 upsampling (align_corners=False) composed with a
# 5-tap kernel: row a gives, for taps K[-2..2], the coefficients of the four
# low-resolution samples x[p-2..p+1] feeding output 2p (a=0) or 2p-1 (a=1).
_PHASES = torch.tensor(
    [
        [[0.25, 0, 0, 0, 0], [0.75, 0.75, 0.25, 0, 0], [0, 0.25, 0.75, 0.75, 0.25], [0, 0, 0, 0.25, 0.75]],
        [[0.75, 0.25, 0, 0, 0], [0.25, 0.75, 0.75, 0.25, 0], [0, 0, 0.25, 0.75, 0.75], [0, 0, 0, 0, 0.25]],
    ],
    dtype=torch.float64,
)


class PolyphaseUpsampleConv(nn.Module):
    """Exact rewrite of :class:`UpsampleConvLayer` (k5, padding 2, ReLU, no norm).

    With ``x`` replicate-padded by 2, the upsampled image ``U`` is reproduced
    exactly inside ``[0, 2H) x [0, 2W)``, but its 2-pixel ring (zero in the
    reference) takes the edge values of ``U``.  That ring's contribution to the
    two outermost output rows/columns is subtracted: rows via a 1x5 conv of
    ``U``'s first/last row (zero-padded sideways), columns via a 5x1 conv of its
    first/last column (replicate-padded vertically, which also covers corners).
    """

    def __init__(self, layer: UpsampleConvLayer) -> None:
        super().__init__()
        conv = layer.conv2d
        if conv.kernel_size != (5, 5) or conv.padding != (2, 2) or hasattr(layer, "norm_layer"):
            msg = "polyphase rewrite needs a k5/p2 upsample conv without normalisation"
            raise ValueError(msg)
        k = conv.weight.detach().double()
        cout, cin = k.shape[:2]
        self.cout = cout
        self.reference = layer  # tiny inputs (< 2 px) have no interior to polyphase
        # poly[a, b, c, i, u, v] = sum_{s,t} P[a, u, s] K[c, i, s, t] P[b, v, t]; phase-major channels
        # keep each phase a contiguous channel block in channels-last memory.
        poly = torch.einsum("aus,cist,bvt->abciuv", _PHASES, k, _PHASES)
        self.poly_weight = nn.Parameter(poly.reshape(4 * cout, cin, 4, 4).float(), requires_grad=False)
        self.poly_bias = nn.Parameter(conv.bias.detach().repeat(4).float(), requires_grad=False)
        # Ring corrections, as matrices over 5-tap windows (cin * 5 -> 2 * cout): a 1-row conv is
        # slow in oneDNN, a small GEMM is not.  Top rows 0, 1 see U's first row through
        # K[-2] + K[-1] and K[-2]; bottom rows -2, -1 see its last row through K[2] and K[1] + K[2];
        # columns likewise.
        edges = {
            "top": (k[:, :, 0] + k[:, :, 1], k[:, :, 0]),
            "bottom": (k[:, :, 4], k[:, :, 3] + k[:, :, 4]),
            "left": (k[:, :, :, 0] + k[:, :, :, 1], k[:, :, :, 0]),
            "right": (k[:, :, :, 4], k[:, :, :, 3] + k[:, :, :, 4]),
        }
        for name, (first, second) in edges.items():  # each (cout, cin, 5)
            weight = torch.stack([first, second]).reshape(2 * cout, cin * 5)
            self.register_parameter(f"{name}_weight", nn.Parameter(weight.float(), requires_grad=False))

    def forward(self, x: Tensor) -> Tensor:
        n, _, h, w = x.shape
        if h < 2 or w < 2:
            return self.reference(x)
        c = self.cout
        phases = F.conv2d(F.pad(x, (2, 2, 2, 2), mode="replicate"), self.poly_weight, self.poly_bias)
        # out[2i + a, 2j + b] = phase (a, b) at (i + a, j + b); assembled channels-last (N, 2H, 2W, C).
        nhwc = phases.permute(0, 2, 3, 1)
        rows = [
            torch.stack([nhwc[:, a : a + h, b : b + w, (2 * a + b) * c : (2 * a + b + 1) * c] for b in (0, 1)], dim=3)
            for a in (0, 1)
        ]
        out = torch.stack(rows, dim=2).reshape(n, 2 * h, 2 * w, c).permute(0, 3, 1, 2)
        # First/last row and column of the upsampled image (1-D interpolation of x's edges).
        first_row = F.interpolate(x[:, :, :1, :], size=(1, 2 * w), mode="bilinear", align_corners=False)
        last_row = F.interpolate(x[:, :, h - 1 :, :], size=(1, 2 * w), mode="bilinear", align_corners=False)
        first_col = F.interpolate(x[:, :, :, :1], size=(2 * h, 1), mode="bilinear", align_corners=False)
        last_col = F.interpolate(x[:, :, :, w - 1 :], size=(2 * h, 1), mode="bilinear", align_corners=False)
        top = _edge_filter(first_row[:, :, 0], self.top_weight, "zeros").view(n, 2, c, 2 * w).transpose(1, 2)
        bottom = _edge_filter(last_row[:, :, 0], self.bottom_weight, "zeros").view(n, 2, c, 2 * w).transpose(1, 2)
        left = _edge_filter(first_col[..., 0], self.left_weight, "replicate")
        right = _edge_filter(last_col[..., 0], self.right_weight, "replicate")
        out = torch.cat((out[:, :, :2] - top, out[:, :, 2:-2], out[:, :, -2:] - bottom), dim=2)
        left = left.view(n, 2, c, 2 * h).permute(0, 2, 3, 1)
        right = right.view(n, 2, c, 2 * h).permute(0, 2, 3, 1)
        out = torch.cat((out[..., :2] - left, out[..., 2:-2], out[..., -2:] - right), dim=3)
        return torch.relu(out)


class FastConvLSTM(nn.Module):
    """:class:`ConvLSTM` with a fused gate expression and an fp32 cell state."""

    def __init__(self, block: ConvLSTM) -> None:
        super().__init__()
        self.hidden_size = block.hidden_size
        self.Gates = block.Gates

    def forward(self, x: Tensor, state: tuple[Tensor, Tensor] | None) -> tuple[Tensor, Tensor]:
        if state is None:
            prev_h = torch.zeros_like(x)
            prev_c = torch.zeros_like(x, dtype=torch.float32)
        else:
            prev_h, prev_c = state
        gates = self.Gates(torch.cat((x, prev_h), 1)).float()
        in_gate, forget_gate, out_gate, cell_gate = gates.chunk(4, 1)
        cell = torch.sigmoid(forget_gate) * prev_c + torch.sigmoid(in_gate) * torch.tanh(cell_gate)
        hidden = (torch.sigmoid(out_gate) * torch.tanh(cell)).to(x.dtype)
        return hidden, cell


class FastE2DepthNet(nn.Module):
    """Inference-only twin of :class:`E2DepthNet` (same inputs, outputs and state layout)."""

    def __init__(self, model: E2DepthNet) -> None:
        super().__init__()
        self.config = model.config
        unet = copy.deepcopy(model.unetrecurrent).eval()
        for encoder in unet.encoders:
            if isinstance(encoder.recurrent_block, ConvLSTM):
                encoder.recurrent_block = FastConvLSTM(encoder.recurrent_block)
        unet.decoders = nn.ModuleList(PolyphaseUpsampleConv(d) if _polyphase_ok(d) else d for d in unet.decoders)
        for p in unet.parameters():
            p.requires_grad_(False)
        self.unetrecurrent = unet

    def forward(self, x: Tensor, states: list | None = None) -> tuple[Tensor, list]:
        return self.unetrecurrent(x, states)


def _edge_filter(line: Tensor, weight: Tensor, padding: str) -> Tensor:
    """5-tap filter along a line (N, C, L) with a (K, C * 5) matrix -> (N, K, L); pad 2 each side."""
    length = line.shape[-1]
    padded = F.pad(line, (2, 2), mode="constant" if padding == "zeros" else padding)
    windows = torch.stack([padded[..., t : t + length] for t in range(5)], dim=2)  # (N, C, 5, L)
    return torch.einsum("kj,njl->nkl", weight, windows.flatten(1, 2))


def _polyphase_ok(decoder: nn.Module) -> bool:
    return (
        isinstance(decoder, UpsampleConvLayer)
        and not hasattr(decoder, "norm_layer")
        and decoder.conv2d.kernel_size == (5, 5)
        and decoder.conv2d.padding == (2, 2)
    )

"""The E2Depth recurrent UNet (official ``E2VIDRecurrent`` / ``UNetRecurrent``), no I/O."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from e2depth_ros.model.config import ModelConfig
from e2depth_ros.model.layers import (
    ConvLayer,
    RecurrentConvLayer,
    ResidualBlock,
    TransposedConvLayer,
    UpsampleConvLayer,
)

__all__ = ["E2DepthNet", "UNetRecurrent"]


class UNetRecurrent(nn.Module):
    """head -> recurrent encoders -> residual blocks -> decoders (+skips) -> 1x1 pred -> sigmoid.

    Input (N, num_bins, H, W) with H, W multiples of ``2**num_encoders``; output
    (N, 1, H, W) in (0, 1) = normalised log depth.  ``states`` is one entry per
    encoder: ``(h, c)`` for ConvLSTM, ``h`` for ConvGRU, ``None`` for zeros.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        base, n_enc, norm = config.base_num_channels, config.num_encoders, config.norm
        self.num_encoders = n_enc
        self.skip_sum = config.skip_type == "sum"
        self.head = ConvLayer(config.num_bins, base, kernel_size=5, stride=1, padding=2)
        self.encoders = nn.ModuleList(
            RecurrentConvLayer(
                base * 2**i,
                base * 2 ** (i + 1),
                kernel_size=5,
                stride=2,
                padding=2,
                recurrent_block_type=config.recurrent_block_type,
                norm=norm,
            )
            for i in range(n_enc)
        )
        max_channels = base * 2**n_enc
        self.resblocks = nn.ModuleList(
            ResidualBlock(max_channels, norm=norm) for _ in range(config.num_residual_blocks)
        )
        widen = 1 if self.skip_sum else 2
        decoders: list[nn.Module] = []
        for size in reversed([base * 2 ** (i + 1) for i in range(n_enc)]):
            if config.use_upsample_conv:
                decoders.append(UpsampleConvLayer(widen * size, size // 2, kernel_size=5, padding=2, norm=norm))
            else:
                decoders.append(TransposedConvLayer(widen * size, size // 2, kernel_size=5, padding=2, norm=norm))
        self.decoders = nn.ModuleList(decoders)
        self.pred = ConvLayer(widen * base, 1, kernel_size=1, relu=False, norm=norm)

    def _skip(self, x: Tensor, skip: Tensor) -> Tensor:
        return x + skip if self.skip_sum else torch.cat((x, skip), 1)

    def forward(self, x: Tensor, states: list | None = None) -> tuple[Tensor, list]:
        x = self.head(x)
        head = x
        if states is None:
            states = [None] * self.num_encoders
        blocks, new_states = [], []
        for encoder, state in zip(self.encoders, states, strict=True):
            x, new_state = encoder(x, state)
            blocks.append(x)
            new_states.append(new_state)
        for resblock in self.resblocks:
            x = resblock(x)
        for i, decoder in enumerate(self.decoders):
            x = decoder(self._skip(x, blocks[self.num_encoders - i - 1]))
        return torch.sigmoid(self.pred(self._skip(x, head))), new_states


class E2DepthNet(nn.Module):
    """Official ``E2VIDRecurrent``: the UNet under the attribute ``unetrecurrent``.

    Keeping that attribute name makes every parameter key (``unetrecurrent.head.conv2d.weight``
    ...) identical to the official state dict, so ``load_state_dict(strict=True)``
    works on official checkpoints.  Training calls :meth:`forward` directly with
    a batch dimension and carries ``states`` itself.
    """

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = config or ModelConfig()
        self.unetrecurrent = UNetRecurrent(self.config)

    @property
    def num_bins(self) -> int:
        return self.config.num_bins

    @property
    def num_encoders(self) -> int:
        return self.config.num_encoders

    def forward(self, x: Tensor, states: list | None = None) -> tuple[Tensor, list]:
        """(N, num_bins, H, W) voxels + states -> ((N, 1, H, W) log depth in (0, 1), new states)."""
        return self.unetrecurrent(x, states)

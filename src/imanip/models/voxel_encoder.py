"""The voxel encoder: a compact 3D convolutional UNet over the 10-channel grid."""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor, nn

# PerAct's convolutions use leaky ReLU and no normalisation; without normalisation
# layers a frozen encoder has no running statistics that could still drift.
_SLOPE = 0.02


def conv3d_block(cin: int, cout: int, kernel: int = 3, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv3d(cin, cout, kernel, stride=stride, padding=kernel // 2),
        nn.LeakyReLU(_SLOPE, inplace=True),
    )


class _Up(nn.Module):
    """Double the resolution, then fuse with the skip features of that level."""

    def __init__(self, cin: int, cskip: int, cout: int):
        super().__init__()
        self.up = nn.ConvTranspose3d(cin, cskip, kernel_size=3, stride=2, padding=1)
        self.act = nn.LeakyReLU(_SLOPE, inplace=True)
        self.fuse = conv3d_block(2 * cskip, cout)

    def forward(self, x: Tensor, skip: Tensor) -> Tensor:
        # output_size resolves odd sizes (e.g. 25 -> 13 -> 25) exactly.
        x = self.act(self.up(x, output_size=skip.shape[-3:]))
        return self.fuse(torch.cat([x, skip], dim=1))


class VoxelUNet3D(nn.Module):
    """(B, in_channels, V, V, V) -> (B, out_channels, V, V, V).

    ``channels`` gives the width of each level, the first at full resolution and each
    further one at half the previous resolution; any V works (odd sizes included).
    """

    def __init__(self, in_channels: int = 10, channels: Sequence[int] = (16, 32, 64), out_channels: int = 64):
        super().__init__()
        channels = [int(c) for c in channels]
        if not channels:
            raise ValueError("VoxelUNet3D: channels must name at least one level")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.stem = conv3d_block(in_channels, channels[0])
        self.down = nn.ModuleList(
            nn.Sequential(conv3d_block(channels[i - 1], channels[i], stride=2), conv3d_block(channels[i], channels[i]))
            for i in range(1, len(channels))
        )
        self.up = nn.ModuleList(
            _Up(channels[i], channels[i - 1], channels[i - 1]) for i in range(len(channels) - 1, 0, -1)
        )
        self.head = nn.Sequential(nn.Conv3d(channels[0], out_channels, 1), nn.LeakyReLU(_SLOPE, inplace=True))

    def forward(self, x: Tensor) -> Tensor:
        if x.dim() != 5 or x.shape[1] != self.in_channels:
            raise ValueError(
                f"VoxelUNet3D: expected (B, {self.in_channels}, V, V, V), got {tuple(x.shape)}"
            )
        x = self.stem(x)
        skips = [x]
        for down in self.down:
            x = down(x)
            skips.append(x)
        skips.pop()
        for up in self.up:
            x = up(x, skips.pop())
        return self.head(x)

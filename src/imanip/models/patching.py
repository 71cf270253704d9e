"""Voxel features <-> patch tokens."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .conv import Conv3d


class PatchEmbed3d(nn.Module):
    """(B, C, V, V, V) -> (B, (V/p)^3, dim): a 3D convolution with kernel = stride = p.

    Tokens are ordered like the grid (x slowest, z fastest), matching
    :func:`tokens_to_grid`.
    """

    def __init__(self, in_channels: int, dim: int, patch_size: int):
        super().__init__()
        self.patch_size = patch_size
        self.proj = Conv3d(in_channels, dim, kernel_size=patch_size, stride=patch_size)
        self.act = nn.LeakyReLU(0.02, inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        if any(s % self.patch_size for s in x.shape[-3:]):
            raise ValueError(
                f"PatchEmbed3d: grid sides {tuple(x.shape[-3:])} must be multiples of the patch size {self.patch_size}"
            )
        if x.device.type == "cpu" and torch.is_autocast_enabled("cpu"):
            # torch 2.13's CPU bf16 convolution with kernel = stride = 4 (or 8) on 16 or 24
            # input channels returns wrong values (relative error 1.2 against float64; its
            # gradients are right), on AMX Xeons; the cpu size's patch embedding is exactly
            # that shape. In float32 it is exact and costs little (one strided conv).
            with torch.autocast("cpu", enabled=False):
                y = self.proj(x.float())
        else:
            y = self.proj(x)
        return self.act(y).flatten(2).transpose(1, 2)


def tokens_to_grid(tokens: Tensor, side: int) -> Tensor:
    """(B, side^3, C) -> (B, C, side, side, side)."""
    b, n, c = tokens.shape
    if n != side**3:
        raise ValueError(f"tokens_to_grid: expected {side**3} tokens for a {side}^3 grid, got {n}")
    return tokens.transpose(1, 2).reshape(b, c, side, side, side)

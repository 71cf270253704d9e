"""Voxel features <-> patch tokens."""

from __future__ import annotations

from torch import Tensor, nn


class PatchEmbed3d(nn.Module):
    """(B, C, V, V, V) -> (B, (V/p)^3, dim): a 3D convolution with kernel = stride = p.

    Tokens are ordered like the grid (x slowest, z fastest), matching
    :func:`tokens_to_grid`.
    """

    def __init__(self, in_channels: int, dim: int, patch_size: int):
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Conv3d(in_channels, dim, kernel_size=patch_size, stride=patch_size)
        self.act = nn.LeakyReLU(0.02, inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        if any(s % self.patch_size for s in x.shape[-3:]):
            raise ValueError(
                f"PatchEmbed3d: grid sides {tuple(x.shape[-3:])} must be multiples of the patch size {self.patch_size}"
            )
        return self.act(self.proj(x)).flatten(2).transpose(1, 2)


def tokens_to_grid(tokens: Tensor, side: int) -> Tensor:
    """(B, side^3, C) -> (B, C, side, side, side)."""
    b, n, c = tokens.shape
    if n != side**3:
        raise ValueError(f"tokens_to_grid: expected {side**3} tokens for a {side}^3 grid, got {n}")
    return tokens.transpose(1, 2).reshape(b, c, side, side, side)

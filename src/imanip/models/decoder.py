"""The policy decoder: Perceiver tokens + UNet features -> the four action heads.

* translation: one logit per voxel of the full V^3 grid, from the patch tokens
  upsampled by a transposed convolution (kernel = stride = patch) and fused with the
  UNet's full-resolution features;
* offset (optional): 3 channels per voxel beside the translation logit, the target's
  position inside its voxel in voxel units (-0.5..0.5 per axis);
* rotation (3 x bins), gripper open (2), ignore-collision (2): from a global summary
  of those fused features - a global max pool and a 3D spatial softmax (the expected
  position of each channel's activation) - plus a max pool over the output tokens,
  through an MLP. The MLP's last hidden layer is also returned as ``features`` (a
  per-sample embedding, e.g. for exemplar selection).
"""

from __future__ import annotations

from typing import Dict

import torch
from torch import Tensor, nn

from .patching import tokens_to_grid
from .voxel_encoder import conv3d_block

_SLOPE = 0.02


class SpatialSoftmax3d(nn.Module):
    """(B, C, X, Y, Z) -> (B, 3C): per channel, the softmax-weighted mean voxel
    position, each coordinate in [-1, 1]."""

    def forward(self, x: Tensor) -> Tensor:
        b, c, sx, sy, sz = x.shape
        weights = torch.softmax(x.float().reshape(b, c, -1), dim=-1).reshape(b, c, sx, sy, sz)
        out = []
        for dim, size in ((2, sx), (3, sy), (4, sz)):
            coords = torch.linspace(-1.0, 1.0, size, device=x.device)
            marginal = weights.sum(dim=[d for d in (2, 3, 4) if d != dim])  # (B, C, size)
            out.append((marginal * coords).sum(-1))
        return torch.cat(out, dim=-1)


class ActionDecoder(nn.Module):
    def __init__(
        self,
        *,
        voxel_size: int,
        patch_size: int,
        token_dim: int,
        skip_dim: int,
        up_dim: int,
        dim: int,
        hidden: int,
        rotation_bins: int = 72,
        offset_head: bool = False,
    ):
        super().__init__()
        self.voxel_size = voxel_size
        self.grid_patches = voxel_size // patch_size
        self.rotation_bins = rotation_bins
        self.up = nn.Sequential(
            nn.ConvTranspose3d(token_dim, up_dim, kernel_size=patch_size, stride=patch_size),
            nn.LeakyReLU(_SLOPE, inplace=True),
        )
        self.fuse = conv3d_block(up_dim + skip_dim, dim)
        self.trans_head = nn.Conv3d(dim, 1, kernel_size=1)
        self.offset_head = nn.Conv3d(dim, 3, kernel_size=1) if offset_head else None
        self.spatial_softmax = SpatialSoftmax3d()
        self.mlp = nn.Sequential(
            nn.Linear(dim * 4 + token_dim, hidden),
            nn.LeakyReLU(_SLOPE, inplace=True),
            nn.Linear(hidden, hidden),
            nn.LeakyReLU(_SLOPE, inplace=True),
        )
        self.rot_head = nn.Linear(hidden, 3 * rotation_bins)
        self.grip_head = nn.Linear(hidden, 2)
        self.collision_head = nn.Linear(hidden, 2)

    def forward(self, tokens: Tensor, skip: Tensor) -> Dict[str, Tensor]:
        """tokens (B, (V/p)^3, token_dim), skip (B, skip_dim, V, V, V)."""
        x = self.up(tokens_to_grid(tokens, self.grid_patches))
        x = self.fuse(torch.cat([x, skip.to(x.dtype)], dim=1))
        trans = self.trans_head(x).squeeze(1)
        pooled = torch.cat(
            [x.amax(dim=(2, 3, 4)).float(), self.spatial_softmax(x), tokens.amax(dim=1).float()], dim=-1
        )
        features = self.mlp(pooled)
        b = tokens.shape[0]
        out = {} if self.offset_head is None else {"offset": self.offset_head(x)}
        return {
            **out,
            "trans": trans,
            "rot": self.rot_head(features).reshape(b, 3, self.rotation_bins),
            "grip": self.grip_head(features),
            "collision": self.collision_head(features),
            "features": features,
        }

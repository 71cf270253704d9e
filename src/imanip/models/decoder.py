"""The policy decoder: Perceiver tokens + UNet features -> the four action heads.

* translation: one logit per voxel of the full V^3 grid, from the patch tokens
  upsampled by a transposed convolution (kernel = stride = patch) and fused with the
  UNet's full-resolution features;
* offset (optional): 3 channels per voxel beside the translation logit, the target's
  position inside its voxel in voxel units (-0.5..0.5 per axis);
* rotation (3 x bins), gripper open (2), ignore-collision (2): from a global summary
  of those fused features - a global max pool and a 3D spatial softmax (the expected
  position of each channel's activation) - plus a max pool over the output tokens,
  and (``proprio_dim > 0``) the standardised proprioception itself, through an MLP
  (with ``feature_norm``, a LayerNorm on its output). The MLP's output is also
  returned as ``features`` (a per-sample embedding, e.g. for exemplar selection).

With ``local_features`` the MLP also reads what the network sees *at the target*: the
fused features of the target voxel and the output token of its patch. The target is
the demonstrated keyframe's voxel while training (teacher forcing) and the argmax of
the translation heatmap otherwise, so the rotation is read next to the object it
depends on (as RVT and Act3D do) instead of from a global pool.

With ``language_dim`` the fused features are scaled and shifted by the pooled
instruction (:class:`~imanip.models.conditioning.LanguageFiLM`) before any head reads
them.

Why the proprioception goes straight into the MLP: whether the gripper should open or
the next rotation comes is mostly a question of where the episode is, and the pooled
scene summary varies by only a few percent across an episode's keyframes. Reaching
the heads only through the Perceiver, the gripper head stayed at its label prior for
hundreds of steps even on one demo (docs/results.md).
"""

from __future__ import annotations

from typing import Dict, Optional

import torch
from torch import Tensor, nn

from .conv import Conv3d, ConvTranspose3d
from .patching import tokens_to_grid
from .conditioning import LanguageFiLM
from .voxel_encoder import conv3d_block, fuse_skip, fused_width
from .voxelizer import argmax_voxel, gather_voxels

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
        proprio_dim: int = 0,
        feature_norm: bool = False,
        conv_norm: Optional[str] = None,
        local_features: bool = False,
        language_dim: int = 0,
        fuse_kernel: int = 3,
        skip_fusion: str = "concat",
    ):
        super().__init__()
        if fuse_kernel < 1 or fuse_kernel % 2 == 0:
            raise ValueError(f"ActionDecoder: fuse_kernel must be a positive odd int, got {fuse_kernel!r}")
        self.skip_fusion = skip_fusion
        self.voxel_size = voxel_size
        self.grid_patches = voxel_size // patch_size
        self.rotation_bins = rotation_bins
        self.up = nn.Sequential(
            ConvTranspose3d(token_dim, up_dim, kernel_size=patch_size, stride=patch_size),
            nn.LeakyReLU(_SLOPE, inplace=True),
        )
        self.fuse = conv3d_block(fused_width(up_dim, skip_dim, skip_fusion, "ActionDecoder"), dim, kernel=fuse_kernel,
                                 norm=conv_norm)
        self.language_film = LanguageFiLM(language_dim, dim) if language_dim else None
        self.proprio_dim = int(proprio_dim)
        self.patch_size = patch_size
        self.local_features = bool(local_features)
        self.trans_head = Conv3d(dim, 1, kernel_size=1)
        self.offset_head = Conv3d(dim, 3, kernel_size=1) if offset_head else None
        self.spatial_softmax = SpatialSoftmax3d()
        layers = [
            nn.Linear(dim * 4 + token_dim + self.proprio_dim + (dim + token_dim if local_features else 0), hidden),
            nn.LeakyReLU(_SLOPE, inplace=True),
            nn.Linear(hidden, hidden),
            nn.LeakyReLU(_SLOPE, inplace=True),
        ]
        if feature_norm:
            layers.append(nn.LayerNorm(hidden))
        self.mlp = nn.Sequential(*layers)
        self.rot_head = nn.Linear(hidden, 3 * rotation_bins)
        self.grip_head = nn.Linear(hidden, 2)
        self.collision_head = nn.Linear(hidden, 2)

    def _local(self, x: Tensor, tokens: Tensor, trans: Tensor, index: Optional[Tensor]) -> Tensor:
        """The fused voxel feature and the patch token at ``index`` (B, 3), or at the argmax."""
        b, v = trans.shape[0], self.voxel_size
        if index is None:
            index = argmax_voxel(trans.detach())
        elif index.shape != (b, 3):
            raise ValueError(f"ActionDecoder: target index must be ({b}, 3), got {tuple(index.shape)}")
        index = index.long().clamp(0, v - 1)
        voxel = gather_voxels(x, index)
        rows = torch.arange(b, device=x.device)
        g, p = self.grid_patches, self.patch_size
        patch = (index[:, 0] // p) * g * g + (index[:, 1] // p) * g + index[:, 2] // p
        return torch.cat([voxel.float(), tokens[rows, patch].float()], dim=-1)

    def forward(self, tokens: Tensor, skip: Tensor, proprio: Optional[Tensor] = None,
                target_index: Optional[Tensor] = None, language: Optional[Tensor] = None) -> Dict[str, Tensor]:
        """tokens (B, (V/p)^3, token_dim), skip (B, skip_dim, V, V, V), proprio (B, proprio_dim),
        target_index (B, 3): the voxel whose local features the heads read (default: the argmax),
        language (B, language_dim): the pooled instruction (with ``language_dim``)."""
        if self.proprio_dim and (proprio is None or proprio.shape != (tokens.shape[0], self.proprio_dim)):
            got = None if proprio is None else tuple(proprio.shape)
            raise ValueError(f"ActionDecoder: proprio must be ({tokens.shape[0]}, {self.proprio_dim}), got {got}")
        if self.language_film is not None and language is None:
            raise ValueError("ActionDecoder: built with language_dim, so forward needs the pooled instruction")
        x = self.up(tokens_to_grid(tokens, self.grid_patches))
        x = self.fuse(fuse_skip(x, skip, self.skip_fusion))
        if self.language_film is not None:
            x = self.language_film(x, language)
        trans = self.trans_head(x).squeeze(1)
        summary = [x.amax(dim=(2, 3, 4)).float(), self.spatial_softmax(x), tokens.amax(dim=1).float()]
        if self.proprio_dim:
            summary.append(proprio.float())
        if self.local_features:
            summary.append(self._local(x, tokens, trans, target_index))
        pooled = torch.cat(summary, dim=-1)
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

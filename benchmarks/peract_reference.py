"""A PerAct-shaped reference network for the step benchmark (``train_step.py --reference``).

Written from PerAct's published architecture (Shridhar et al., CoRL 2022, "Perceiver-Actor"),
at the size of the policy it is compared with (``PolicyConfig.cpu``: a 32^3 voxel grid of
10 channels (RGB, XYZ, occupancy, voxel index), 16 image channels, 128 latents of width 128,
six latent self-attention layers), with PerAct's attention widths (8 heads of 64; one
cross-attention head of 64) or the policy's own (``attention="policy"``). The parts, in PerAct's order:

* a 1^3 convolution of the voxel grid to 16 channels (``d0``), then the patch embedding, a
  3D convolution with a 5^3 kernel and stride 4 (32^3 -> 8^3 patches);
* proprioception through one linear layer, tiled over the patches and concatenated
  (16 + 16 = 32 channels per input token), the instruction's tokens projected to the same
  width and put before the patches, learned positions over the whole sequence;
* a cross-attention from the latents into the input tokens (1 head), six pre-norm
  self-attention blocks over the latents, a cross-attention from the input tokens back
  to the latents;
* a transposed 3D convolution back to 32^3, concatenated with ``d0``, a 3^3 convolution,
  and a 3^3 convolution to one translation logit per voxel;
* rotation, gripper and collision logits from an MLP over a strided 3^3 convolution of
  that map, max- and mean-pooled, and the max-pooled output tokens.

It is a timing reference only: no dropout, no normalisation in the convolutions (PerAct
uses none in its voxel path), float32. The language tokens are the ``cpu`` policy's own
token embedding, so both networks read the same instruction tensor.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from imanip.models import PolicyConfig, TokenEmbeddingLanguageEncoder, Voxelizer


def _act() -> nn.Module:
    return nn.LeakyReLU(0.02)


class _Attention(nn.Module):
    def __init__(self, query_dim: int, context_dim: int, heads: int, dim_head: int):
        super().__init__()
        inner = heads * dim_head
        self.heads = heads
        self.to_q = nn.Linear(query_dim, inner, bias=False)
        self.to_kv = nn.Linear(context_dim, 2 * inner, bias=False)
        self.to_out = nn.Linear(inner, query_dim)

    def forward(self, x: Tensor, context: Tensor) -> Tensor:
        b, n, _ = x.shape
        q = self.to_q(x)
        k, v = self.to_kv(context).chunk(2, dim=-1)
        q, k, v = (t.reshape(b, t.shape[1], self.heads, -1).transpose(1, 2) for t in (q, k, v))
        out = F.scaled_dot_product_attention(q, k, v)
        return self.to_out(out.transpose(1, 2).reshape(b, n, -1))


class _FeedForward(nn.Module):
    def __init__(self, dim: int, mult: int = 4):
        super().__init__()
        # PerAct's feed-forward is a GEGLU: half of the hidden width gates the other half.
        self.up = nn.Linear(dim, dim * mult * 2)
        self.down = nn.Linear(dim * mult, dim)

    def forward(self, x: Tensor) -> Tensor:
        a, gate = self.up(x).chunk(2, dim=-1)
        return self.down(a * F.gelu(gate))


class _CrossBlock(nn.Module):
    def __init__(self, query_dim: int, context_dim: int, heads: int, dim_head: int, ff: bool = True):
        super().__init__()
        self.norm_q, self.norm_c = nn.LayerNorm(query_dim), nn.LayerNorm(context_dim)
        self.attn = _Attention(query_dim, context_dim, heads, dim_head)
        self.ff = nn.Sequential(nn.LayerNorm(query_dim), _FeedForward(query_dim)) if ff else None

    def forward(self, x: Tensor, context: Tensor) -> Tensor:
        x = x + self.attn(self.norm_q(x), self.norm_c(context))
        return x + self.ff(x) if self.ff is not None else x


class _SelfBlock(nn.Module):
    def __init__(self, dim: int, heads: int, dim_head: int):
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.attn = _Attention(dim, dim, heads, dim_head)
        self.ff = nn.Sequential(nn.LayerNorm(dim), _FeedForward(dim))

    def forward(self, x: Tensor) -> Tensor:
        h = self.norm(x)
        x = x + self.attn(h, h)
        return x + self.ff(x)


class PerActReference(nn.Module):
    """PerAct's voxel-language Perceiver at a given grid size; see the module docstring."""

    def __init__(
        self,
        cfg: PolicyConfig,
        im_channels: int = 16,
        patch_kernel: int = 5,
        patch_stride: int = 4,
        rotation_bins: int = 72,
        attention: str = "peract",
    ):
        super().__init__()
        # The latent array is the compared policy's own (128 x 128, depth 6 in the cpu size).
        # Its attention widths are PerAct's (8 latent heads of 64, one cross head of 64) or,
        # with attention="policy", the compared policy's own.
        num_latents, latent_dim, depth = cfg.num_latents, cfg.latent_dim, cfg.depth
        if attention == "peract":
            latent_heads, latent_dim_head, cross_dim_head = 8, 64, 64
        elif attention == "policy":
            latent_heads, latent_dim_head, cross_dim_head = cfg.latent_heads, cfg.latent_dim_head, cfg.cross_dim_head
        else:
            raise ValueError(f"PerActReference: attention must be 'peract' or 'policy', got {attention!r}")
        v = cfg.voxel_size
        if v % patch_stride:
            raise ValueError(f"PerActReference: voxel_size {v} is not a multiple of patch_stride {patch_stride}")
        self.grid = v // patch_stride
        self.rotation_bins = rotation_bins
        self.voxelizer = Voxelizer(cfg.scene_bounds, v)
        self.language = TokenEmbeddingLanguageEncoder(cfg.lang_dim, cfg.lang_max_length, cfg.lang_vocab_size)
        c = im_channels
        input_dim = 2 * c
        self.input_preprocess = nn.Sequential(nn.Conv3d(10, c, 1), _act())
        self.patchify = nn.Sequential(
            nn.Conv3d(c, c, patch_kernel, stride=patch_stride, padding=(patch_kernel - 1) // 2), _act())
        self.proprio = nn.Sequential(nn.Linear(cfg.proprio_dim, c), _act())
        self.lang_proj = nn.Linear(cfg.lang_dim, input_dim)
        seq = cfg.lang_max_length + self.grid**3
        self.pos = nn.Parameter(torch.randn(1, seq, input_dim) * 0.02)
        self.latents = nn.Parameter(torch.randn(num_latents, latent_dim) * 0.02)
        self.encode = _CrossBlock(latent_dim, input_dim, 1, cross_dim_head)
        self.layers = nn.ModuleList(_SelfBlock(latent_dim, latent_heads, latent_dim_head) for _ in range(depth))
        self.decode = _CrossBlock(input_dim, latent_dim, 1, cross_dim_head, ff=False)
        self.up = nn.Sequential(
            nn.ConvTranspose3d(input_dim, c, patch_stride, stride=patch_stride), _act())
        self.final = nn.Sequential(nn.Conv3d(2 * c, c, 3, padding=1), _act())
        self.trans = nn.Conv3d(c, 1, 3, padding=1)
        self.summary = nn.Sequential(nn.Conv3d(c, c, 3, stride=3), _act())
        self.heads = nn.Sequential(
            nn.Linear(2 * c + input_dim, 256), _act(), nn.Linear(256, 256), _act(),
            nn.Linear(256, 3 * rotation_bins + 2 + 2))

    def forward(self, points: Tensor, colors: Tensor, low_dim: Tensor, instructions) -> dict:
        grid = self.voxelizer(points, colors)  # (B, 10, V, V, V)
        b = grid.shape[0]
        d0 = self.input_preprocess(grid)
        patches = self.patchify(d0)  # (B, c, g, g, g)
        g = self.grid
        prop = self.proprio(low_dim)[:, :, None, None, None].expand(-1, -1, g, g, g)
        tokens = torch.cat([patches, prop], dim=1).flatten(2).transpose(1, 2)  # (B, g^3, 2c)
        lang, _ = self.language(instructions)
        x = torch.cat([self.lang_proj(lang), tokens], dim=1) + self.pos
        latents = self.encode(self.latents.expand(b, -1, -1), x)
        for layer in self.layers:
            latents = layer(latents)
        x = self.decode(x, latents)[:, lang.shape[1]:]
        x = x.transpose(1, 2).reshape(b, -1, g, g, g)
        feat = self.final(torch.cat([self.up(x), d0], dim=1))
        trans = self.trans(feat).flatten(1)  # (B, V^3)
        coarse = self.summary(feat)
        pooled = torch.cat([coarse.amax(dim=(2, 3, 4)), coarse.mean(dim=(2, 3, 4)), x.amax(dim=(2, 3, 4))], 1)
        rest = self.heads(pooled)
        r = self.rotation_bins
        return {
            "trans": trans,
            "rot": rest[:, : 3 * r].reshape(b, 3, r),
            "grip": rest[:, 3 * r: 3 * r + 2],
            "collision": rest[:, 3 * r + 2:],
        }


def reference_loss(net: PerActReference, td) -> Tensor:
    """PerAct's four cross-entropies on a ``train_step.synthetic_batch``."""
    obs, action = td["obs"], td["action"]
    out = net(obs["points"], obs["colors"], obs["low_dim"], list(td["instruction"]))
    v = net.voxelizer.voxel_size
    idx = action["trans_idx"].long()
    flat = (idx[:, 0] * v + idx[:, 1]) * v + idx[:, 2]
    loss = F.cross_entropy(out["trans"], flat)
    loss = loss + F.cross_entropy(out["rot"].reshape(-1, net.rotation_bins), action["rot_idx"].long().reshape(-1))
    loss = loss + F.cross_entropy(out["grip"], action["grip"].long())
    return loss + F.cross_entropy(out["collision"], action["collision"].long())

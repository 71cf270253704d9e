"""Language conditioning that every voxel sees: the instruction pooled to one vector.

PerAct lets the instruction in only through the Perceiver's input cross-attention, as a
few tokens among hundreds of voxel tokens. On two CPU cores and a few thousand steps that
route stayed unused: the five-skill policy's predictions did not move when the
instruction named another tap, drawer, jar or item (docs/results.md). Two short routes
make the instruction as visible as the proprioception already is:

* :class:`LanguageBias` - the pooled instruction, projected to the token width, added to
  every voxel token (as the proprio token is);
* :class:`LanguageFiLM` - a per-channel scale and shift of the decoder's fused voxel
  features (FiLM), so the translation logits become an instruction-dependent readout of
  what each voxel holds ("the cyan one", "the left one").

Both normalise the pooled vector first: the token-embedding encoder starts at 0.02
scale, so an unnormalised projection would hardly move for thousands of steps.

``PolicyConfig.language_film`` switches both on (the ``cpu`` size does). Measured
(docs/results.md): with PerAct's route alone the ``cpu`` model could not fit two demos of
one scene that differ only in their instruction; with these routes it does within 200
steps, and trained without SE(3) augmentation on scenes recorded in two variations the
five-skill policy's predictions follow the instruction on held-out layouts. With the
augmentation's +-8 cm shifts the same routes stayed unused: the shift hides where in the
grid "left" or "the bottom drawer" lies.
"""

from __future__ import annotations

from typing import Tuple

import torch
from torch import Tensor, nn


def pooled_language(tokens: Tensor, pad_mask: Tensor) -> Tensor:
    """(B, L, D) tokens and their (B, L) padding mask (True = padding) -> (B, D): the
    mean over the instruction's real tokens."""
    if tokens.dim() != 3 or pad_mask.shape != tokens.shape[:2]:
        raise ValueError(f"pooled_language: tokens (B, L, D) with a (B, L) mask, got {tuple(tokens.shape)} "
                         f"and {tuple(pad_mask.shape)}")
    keep = (~pad_mask.bool()).unsqueeze(-1).to(tokens.dtype)
    return (tokens * keep).sum(dim=1) / keep.sum(dim=1).clamp(min=1.0)


class LanguageBias(nn.Module):
    """Pooled instruction (B, lang_dim) -> (B, 1, out_dim), to add to every token."""

    def __init__(self, lang_dim: int, out_dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(lang_dim)
        self.proj = nn.Linear(lang_dim, out_dim)

    def forward(self, pooled: Tensor) -> Tensor:
        return self.proj(self.norm(pooled.float())).unsqueeze(1)


class LanguageFiLM(nn.Module):
    """Scale and shift the channels of (B, C, X, Y, Z) features by the pooled instruction.

    The projection starts at zero, so a new module leaves the features as they were and
    the network learns how much to rely on the instruction."""

    def __init__(self, lang_dim: int, channels: int):
        super().__init__()
        self.channels = int(channels)
        self.norm = nn.LayerNorm(lang_dim)
        self.proj = nn.Linear(lang_dim, 2 * self.channels)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def coefficients(self, pooled: Tensor) -> Tuple[Tensor, Tensor]:
        gamma, beta = self.proj(self.norm(pooled.float())).chunk(2, dim=-1)
        return gamma, beta

    def forward(self, x: Tensor, pooled: Tensor) -> Tensor:
        if x.dim() != 5 or x.shape[1] != self.channels:
            raise ValueError(f"LanguageFiLM: features must be (B, {self.channels}, X, Y, Z), got {tuple(x.shape)}")
        if pooled.shape[0] != x.shape[0]:
            raise ValueError(f"LanguageFiLM: {pooled.shape[0]} instructions for a batch of {x.shape[0]}")
        gamma, beta = self.coefficients(pooled)
        shape = (x.shape[0], self.channels, 1, 1, 1)
        return x * (1.0 + gamma.reshape(shape).to(x.dtype)) + beta.reshape(shape).to(x.dtype)

"""The selector interface."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch


@dataclass
class SampleStats:
    """What selectors may look at, one row per sample of the skill."""

    keyframe_idx: torch.Tensor  # (N,) long
    episode: torch.Tensor  # (N,) long
    loss: Optional[torch.Tensor] = None  # (N,) the action loss of each sample
    features: Optional[torch.Tensor] = None  # (N, D)

    def __post_init__(self):
        n = self.keyframe_idx.shape[0]
        for name in ("episode", "loss", "features"):
            t = getattr(self, name)
            if t is not None and t.shape[0] != n:
                raise ValueError(f"SampleStats: {name} has {t.shape[0]} rows, keyframe_idx has {n}")

    def __len__(self) -> int:
        return self.keyframe_idx.shape[0]

    def require(self, name: str, selector: str) -> torch.Tensor:
        t = getattr(self, name)
        if t is None:
            raise ValueError(f"{selector} needs the samples' {name!r} statistics")
        return t


class ExemplarSelector:
    """``select(stats) -> indices`` of the exemplars to keep."""

    #: the statistics this selector reads (the learner computes only those)
    needs: tuple[str, ...] = ()

    def __init__(self, per_keyframe: int = 2, seed: int = 0):
        if per_keyframe < 1:
            raise ValueError(f"{type(self).__name__}: per_keyframe must be >= 1, got {per_keyframe}")
        self.per_keyframe = int(per_keyframe)
        self.seed = seed

    def budget(self, stats: SampleStats) -> int:
        return min(len(stats), self.per_keyframe * int(stats.keyframe_idx.unique().numel()))

    def generator(self, salt: int = 0) -> torch.Generator:
        return torch.Generator().manual_seed(self.seed * 1_000_003 + salt)

    def select(self, stats: SampleStats) -> torch.Tensor:
        raise NotImplementedError

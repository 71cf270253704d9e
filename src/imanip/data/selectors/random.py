"""Random exemplars (ER): the budget drawn uniformly over all samples of the skill."""

from __future__ import annotations

import torch

from .base import ExemplarSelector, SampleStats


class RandomSelector(ExemplarSelector):
    def select(self, stats: SampleStats) -> torch.Tensor:
        return torch.randperm(len(stats), generator=self.generator())[: self.budget(stats)]

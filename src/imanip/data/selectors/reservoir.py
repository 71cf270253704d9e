"""Reservoir sampling over the skill's samples in recording order (a uniform sample of a stream)."""

from __future__ import annotations

import torch

from .base import ExemplarSelector, SampleStats


class ReservoirSelector(ExemplarSelector):
    def select(self, stats: SampleStats) -> torch.Tensor:
        m = self.budget(stats)
        g = self.generator()
        reservoir = list(range(min(m, len(stats))))
        for i in range(m, len(stats)):
            j = int(torch.randint(0, i + 1, (1,), generator=g))
            if j < m:
                reservoir[j] = i
        return torch.tensor(sorted(reservoir), dtype=torch.long)

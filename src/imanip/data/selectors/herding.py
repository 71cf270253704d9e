"""Herding (iCaRL): exemplars whose running feature mean tracks the skill's feature mean."""

from __future__ import annotations

import torch

from .base import ExemplarSelector, SampleStats


def herding(features: torch.Tensor, m: int) -> torch.Tensor:
    f = features.to(torch.float64)
    f = f / f.norm(dim=1, keepdim=True).clamp_min(1e-12)
    mu = f.mean(dim=0)
    chosen: list[int] = []
    acc = torch.zeros_like(mu)
    available = torch.ones(f.shape[0], dtype=torch.bool)
    for k in range(1, min(m, f.shape[0]) + 1):
        # The sample that brings the mean of the chosen set closest to the class mean.
        dist = (mu - (acc + f) / k).norm(dim=1)
        dist[~available] = float("inf")
        j = int(dist.argmin())
        chosen.append(j)
        available[j] = False
        acc += f[j]
    return torch.tensor(chosen, dtype=torch.long)


class HerdingSelector(ExemplarSelector):
    needs = ("features",)

    def select(self, stats: SampleStats) -> torch.Tensor:
        return herding(stats.require("features", "HerdingSelector"), self.budget(stats))

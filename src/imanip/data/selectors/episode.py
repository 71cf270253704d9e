"""Whole episodes: every sample of randomly chosen demos, up to the budget."""

from __future__ import annotations

import torch

from .base import ExemplarSelector, SampleStats


class EpisodeSelector(ExemplarSelector):
    def select(self, stats: SampleStats) -> torch.Tensor:
        budget = self.budget(stats)
        episodes = stats.episode.unique()
        order = episodes[torch.randperm(len(episodes), generator=self.generator())]
        out, total = [], 0
        for e in order.tolist():
            members = torch.nonzero(stats.episode == e).squeeze(-1)
            if out and total + len(members) > budget:
                break
            out.append(members)
            total += len(members)
        return torch.cat(out)[: max(budget, len(out[0]))] if out else torch.empty(0, dtype=torch.long)

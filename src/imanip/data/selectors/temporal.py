"""Temporal replay (iManip, Algorithm 1): K exemplars per keyframe index, by farthest distance.

For each keyframe index of a skill, the exemplars are chosen among that keyframe's
samples so that their action-prediction entropies (here: each sample's action loss under
the trained policy) are as far apart as possible: first the sample with the largest
summed distance to all others, then repeatedly the one with the largest summed distance
to those already chosen.
"""

from __future__ import annotations

import torch

from .base import ExemplarSelector, SampleStats


def farthest_distance_sampling(values: torch.Tensor, k: int) -> torch.Tensor:
    """Indices of ``k`` values (1-D or (N, D)) chosen greedily for the largest summed distance."""
    v = values.reshape(values.shape[0], -1).to(torch.float64)
    n = v.shape[0]
    k = min(k, n)
    if k == 0:
        return torch.empty(0, dtype=torch.long)
    dist = torch.cdist(v, v)
    chosen = [int(dist.sum(dim=1).argmax())]
    taken = torch.zeros(n, dtype=torch.bool)
    taken[chosen[0]] = True
    while len(chosen) < k:
        score = dist[:, chosen].sum(dim=1)
        score[taken] = -1.0
        j = int(score.argmax())
        chosen.append(j)
        taken[j] = True
    return torch.tensor(chosen, dtype=torch.long)


class TemporalReplaySelector(ExemplarSelector):
    needs = ("loss",)

    def select(self, stats: SampleStats) -> torch.Tensor:
        entropy = stats.require("loss", "TemporalReplaySelector")
        out = []
        for kf in stats.keyframe_idx.unique().tolist():
            members = torch.nonzero(stats.keyframe_idx == kf).squeeze(-1)
            pick = farthest_distance_sampling(entropy[members], self.per_keyframe)
            out.append(members[pick])
        return torch.cat(out)

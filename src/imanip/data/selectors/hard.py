"""Hard samples (as in RWalk's hard-exemplar variant): the samples with the highest action loss."""

from __future__ import annotations

import torch

from .base import ExemplarSelector, SampleStats


class HardSampleSelector(ExemplarSelector):
    needs = ("loss",)

    def select(self, stats: SampleStats) -> torch.Tensor:
        loss = stats.require("loss", "HardSampleSelector")
        return torch.argsort(loss, descending=True, stable=True)[: self.budget(stats)]

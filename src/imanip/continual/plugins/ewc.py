"""Elastic Weight Consolidation: after each stage a diagonal Fisher anchors the weights."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Optional

from ...objectives.action_loss import KeyframeActionLoss
from ...objectives.ewc import EWCPenalty, estimate_fisher
from ...data.batches import KeyframeBatches, to_policy_batch
from .base import Plugin, StageContext


@dataclass
class EWC(Plugin):
    kind: ClassVar[str] = "ewc"
    main_option: ClassVar[str] = "ewc_weight"

    ewc_weight: float = 100.0
    #: batches of the stage's data the Fisher is estimated on
    fisher_batches: int = 10

    def __post_init__(self):
        if self.ewc_weight < 0:
            raise ValueError(f"ewc: ewc_weight must be >= 0, got {self.ewc_weight}")
        if self.fisher_batches < 1:
            raise ValueError(f"ewc: fisher_batches must be >= 1, got {self.fisher_batches}")

    def start(self, config) -> None:
        self.fisher: dict = {}
        self.anchor: dict = {}

    def losses(self, ctx: StageContext) -> list:
        if not self.fisher:
            return []
        return [EWCPenalty(ctx.module, self.ewc_weight, fisher=self.fisher, anchor=self.anchor)]

    def after_training(self, ctx: StageContext) -> None:
        source = KeyframeBatches.from_datasets([ctx.datasets[s] for s in ctx.skills], seed=ctx.seed + 7)
        c = ctx.module.policy.config

        def draw():
            return to_policy_batch(source.sample(ctx.train.batch_size), c.scene_bounds, c.voxel_size)

        fisher = estimate_fisher(ctx.module, KeyframeActionLoss(ctx.module), draw, self.fisher_batches)
        # the penalty owns the accumulation: sum the stages' Fishers, anchor the weights now
        penalty = EWCPenalty(ctx.module, self.ewc_weight, fisher=self.fisher, anchor=self.anchor)
        penalty.consolidate(fisher)
        self.fisher, self.anchor = penalty.fisher, penalty.anchor

    def save(self, run_dir: Path, completed: int) -> dict:
        return dict(fisher=self.fisher, anchor=self.anchor)

    def load(self, run_dir: Path, state: Optional[dict]) -> None:
        if state:
            self.fisher, self.anchor = dict(state["fisher"]), dict(state["anchor"])

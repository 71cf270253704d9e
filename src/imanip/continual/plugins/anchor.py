"""Anchor: the stage's trainable weights are pulled toward where the stage started (L2-SP).

Beyond the paper. Under ``heads`` each new skill trains copies of the base's encoder, words
and decoder on its few demos; they fit the demos exactly within a thousand steps while the
held-out match stays at half (``docs/results.md``), and the copies' rotation head ends farther
from the base than the base is from zero. The pull keeps what the base's features knew about
unseen scenes: :class:`~imanip.objectives.anchor.AnchorPenalty` over the named parameter
groups' trainable weights, as they are when the stage's losses are built (after growth and
freezing; on a resumed stage, before its checkpoint is loaded, so the anchor is the same),
from the first incremental stage on (a base stage has no start worth keeping).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ...models.policy import PARAMETER_GROUPS
from ...objectives.anchor import AnchorPenalty
from .base import Plugin, StageContext


@dataclass
class Anchor(Plugin):
    kind: ClassVar[str] = "anchor"
    main_option: ClassVar[str] = "anchor_weight"

    anchor_weight: float = 1.0
    #: parameter groups (VoxelPolicy.parameter_groups) whose trainable weights are anchored:
    #: "heads", the new skills' copies, by default; any group a method trains may be named
    anchor_groups: tuple = ("heads",)

    def __post_init__(self):
        if isinstance(self.anchor_groups, str):
            self.anchor_groups = tuple(g for g in self.anchor_groups.split("+") if g)
        if not (self.anchor_weight >= 0):
            raise ValueError(f"anchor: anchor_weight must be >= 0, got {self.anchor_weight}")
        unknown = [g for g in self.anchor_groups if g not in PARAMETER_GROUPS]
        if not self.anchor_groups or unknown:
            raise ValueError(f"anchor: anchor_groups must name parameter groups among {list(PARAMETER_GROUPS)}, "
                             f"got {list(self.anchor_groups)}")

    def losses(self, ctx: StageContext) -> list:
        if self.anchor_weight == 0 or ctx.stage.index == 0:
            return []
        groups = ctx.module.policy.parameter_groups()
        params = [(n, p) for g in self.anchor_groups for n, p in groups[g] if p.requires_grad]
        if not params:
            ctx.log(f"anchor: nothing trainable in {list(self.anchor_groups)} in stage {ctx.stage.index}; no pull")
            return []
        ctx.log(f"anchor: {sum(p.numel() for _, p in params)} weights of {list(self.anchor_groups)} pulled "
                f"toward the stage's start (weight {self.anchor_weight})")
        return [AnchorPenalty(params, self.anchor_weight)]

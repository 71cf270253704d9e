"""Per-skill low-rank adapters (beyond the paper): the shared network frozen, each new skill its own
rank-r update of the encoder and decoder layers (:meth:`VoxelPolicy.add_adapters`).

The family TAIL (task-specific adapters for imitation learning) belongs to: about 1 % of the
parameters per task on a frozen base. Routing is by instruction as for skill heads
(:func:`~imanip.continual.plugins.heads.routing_tables`), and an adapter is read by its own
skill's rows only, so the old skills' outputs stay bit-identical in every stage while everything
they read stays frozen; the update starts at zero, so growth changes no output either.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Optional

from ...models.policy import ADAPTER_TARGETS
from .base import Plugin, StageContext
from .heads import routing_tables


def adapter_targets(spec: str) -> tuple[str, ...]:
    """``"encoder+decoder"`` -> ("encoder", "decoder"), checked."""
    parts = tuple(p for p in str(spec).split("+") if p)
    unknown = [p for p in parts if p not in ADAPTER_TARGETS]
    if not parts or unknown:
        raise ValueError(f"adapters: adapter_targets must join some of {sorted(ADAPTER_TARGETS)} with '+', "
                         f"got {spec!r}")
    return parts


@dataclass
class SkillAdapters(Plugin):
    kind: ClassVar[str] = "adapters"
    main_option: ClassVar[str] = "adapter_rank"

    #: the rank of every layer's update
    adapter_rank: int = 4
    #: the update's scale is adapter_alpha / adapter_rank (None: 1)
    adapter_alpha: Optional[float] = None
    #: what is adapted: "encoder" (voxel UNet, patch embedding), "decoder", "perceiver" (its
    #: latent blocks, latent decoder and language projection), joined with "+"
    adapter_targets: str = "encoder+decoder"
    #: the adapters learn at this multiple of the stage's learning rate: an update that starts
    #: at zero through a rank-r product underfits at the rate a full network trains at (on
    #: B5-1N1 at 1e-3 slide_block's training keyframes matched .50; at 3x, .98)
    adapter_lr_scale: float = 3.0

    def __post_init__(self):
        if isinstance(self.adapter_rank, bool) or not isinstance(self.adapter_rank, int) or self.adapter_rank < 1:
            raise ValueError(f"adapters: adapter_rank must be a positive int, got {self.adapter_rank!r}")
        if self.adapter_alpha is not None and not self.adapter_alpha > 0:
            raise ValueError(f"adapters: adapter_alpha must be positive (or none), got {self.adapter_alpha!r}")
        adapter_targets(self.adapter_targets)
        scale = self.adapter_lr_scale
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale <= 0:
            raise ValueError(f"adapters: adapter_lr_scale must be a positive number, got {scale!r}")

    def grow(self, ctx: StageContext) -> None:
        if ctx.stage.index == 0:
            return
        policy = ctx.module.policy
        table, others = routing_tables(ctx, policy.adapter_skills)
        new = policy.add_adapters(table, self.adapter_rank, self.adapter_alpha, adapter_targets(self.adapter_targets),
                                  others=others)
        ctx.log(f"adapters: rank {self.adapter_rank} on the {self.adapter_targets} for {list(table)} "
                f"({sum(p.numel() for p in new)} parameters)")

    def learning_rates(self, ctx: StageContext) -> dict:
        return {} if ctx.stage.index == 0 or self.adapter_lr_scale == 1 else {"adapters": float(self.adapter_lr_scale)}

    def freeze_parameters(self, ctx: StageContext) -> None:
        if ctx.stage.index == 0:
            return
        policy = ctx.module.policy
        policy.freeze([g for g in policy.parameter_groups() if g != "adapters"])

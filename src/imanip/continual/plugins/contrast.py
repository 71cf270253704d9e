"""Instruction contrast as a method option: every stage's batches also teach that the
demonstrated target is wrong under another instruction of the same skill
(:mod:`imanip.objectives.instruction_contrast`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Optional

from ... import distributed as dist_utils
from ...objectives.instruction_contrast import InstructionContrastLoss, dataset_alternatives
from .base import Plugin, StageContext


@dataclass
class InstructionContrast(Plugin):
    kind: ClassVar[str] = "instruction_contrast"
    main_option: ClassVar[str] = "contrast_weight"

    contrast_weight: float = 1.0
    #: contrasted samples per (per-rank) batch: the second forward and backward pass runs
    #: over these; None: every sample whose instruction has an alternative
    contrast_samples: Optional[int] = 2

    def __post_init__(self):
        if not (self.contrast_weight >= 0):
            raise ValueError(f"instruction_contrast: contrast_weight must be >= 0, got {self.contrast_weight}")
        if self.contrast_samples is not None and self.contrast_samples < 1:
            raise ValueError(f"instruction_contrast: contrast_samples must be >= 1 or None, got {self.contrast_samples}")

    def losses(self, ctx: StageContext) -> list:
        if self.contrast_weight == 0:
            return []
        # every skill learned so far: replayed samples of old skills can be contrasted too
        alternatives = dataset_alternatives(ctx.datasets[skill] for skill in ctx.stage.learned)
        if not any(alternatives.values()):
            ctx.log(f"stage {ctx.stage.index}: instruction contrast off (every skill's demos use one instruction)")
            return []
        # its own stream per rank, apart from the trainer's (+1 augmentation, +2 dropout, +3 mirror)
        return [InstructionContrastLoss(ctx.module, alternatives, weight=self.contrast_weight,
                                        trans_sigma=ctx.train.trans_sigma, samples=self.contrast_samples,
                                        seed=dist_utils.rank_seed(ctx.seed) + 4)]

"""Distillation from the model before the stage (iManip's L_dis, also TIB's EEIL term)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ...objectives.distillation import DistillationLoss
from .base import StageContext
from .teacher import TeacherPlugin, check_samples, compared_skills


@dataclass
class Distillation(TeacherPlugin):
    kind: ClassVar[str] = "distillation"
    main_option: ClassVar[str] = "distill_weight"

    #: lambda_dis, the weight of the distillation loss
    distill_weight: float = 0.01
    #: the samples distilled: "all" of each batch (the paper), or only the "old" skills'
    #: (the replayed ones: the teacher knows nothing of a new skill, and pulling its samples
    #: towards the teacher works against learning it)
    distill_on: str = "all"

    def __post_init__(self):
        if self.distill_weight < 0:
            raise ValueError(f"distillation: distill_weight must be >= 0, got {self.distill_weight}")
        check_samples("distillation", "distill_on", self.distill_on)

    def losses(self, ctx: StageContext) -> list:
        if self.teacher is None or self.distill_weight == 0:
            return []
        return [DistillationLoss(self.teacher, self.distill_weight, student=ctx.module,
                                 skill_ids=compared_skills(ctx, self.distill_on))]

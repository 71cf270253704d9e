"""Distillation from the model before the stage (iManip's L_dis, also TIB's EEIL term)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ...objectives.distillation import DistillationLoss
from .base import StageContext
from .teacher import TeacherPlugin


@dataclass
class Distillation(TeacherPlugin):
    kind: ClassVar[str] = "distillation"
    main_option: ClassVar[str] = "distill_weight"

    #: lambda_dis, the weight of the distillation loss
    distill_weight: float = 0.01

    def __post_init__(self):
        if self.distill_weight < 0:
            raise ValueError(f"distillation: distill_weight must be >= 0, got {self.distill_weight}")

    def losses(self, ctx: StageContext) -> list:
        if self.teacher is None or self.distill_weight == 0:
            return []
        return [DistillationLoss(self.teacher, self.distill_weight, student=ctx.module)]

"""Learning without Forgetting: the student's softened outputs kept near the teacher's."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ...objectives.lwf import LwFLoss
from .base import StageContext
from .teacher import TeacherPlugin


@dataclass
class LwF(TeacherPlugin):
    kind: ClassVar[str] = "lwf"
    main_option: ClassVar[str] = "lwf_weight"

    lwf_weight: float = 1.0
    temperature: float = 2.0

    def __post_init__(self):
        if self.lwf_weight < 0:
            raise ValueError(f"lwf: lwf_weight must be >= 0, got {self.lwf_weight}")
        if self.temperature <= 0:
            raise ValueError(f"lwf: temperature must be > 0, got {self.temperature}")

    def losses(self, ctx: StageContext) -> list:
        if self.teacher is None or self.lwf_weight == 0:
            return []
        return [LwFLoss(self.teacher, self.lwf_weight, temperature=self.temperature, student=ctx.module)]

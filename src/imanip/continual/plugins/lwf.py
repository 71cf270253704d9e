"""Learning without Forgetting: the student's softened outputs kept near the teacher's."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ...objectives.lwf import LwFLoss
from .base import StageContext
from .teacher import TeacherPlugin, check_samples, compared_skills


@dataclass
class LwF(TeacherPlugin):
    kind: ClassVar[str] = "lwf"
    main_option: ClassVar[str] = "lwf_weight"

    lwf_weight: float = 1.0
    temperature: float = 2.0
    #: the samples compared: "all" of each batch, or only the "old" skills' (replayed ones)
    lwf_on: str = "all"

    def __post_init__(self):
        if self.lwf_weight < 0:
            raise ValueError(f"lwf: lwf_weight must be >= 0, got {self.lwf_weight}")
        if self.temperature <= 0:
            raise ValueError(f"lwf: temperature must be > 0, got {self.temperature}")
        check_samples("lwf", "lwf_on", self.lwf_on)

    def losses(self, ctx: StageContext) -> list:
        if self.teacher is None or self.lwf_weight == 0:
            return []
        return [LwFLoss(self.teacher, self.lwf_weight, temperature=self.temperature, student=ctx.module,
                        skill_ids=compared_skills(ctx, self.lwf_on))]

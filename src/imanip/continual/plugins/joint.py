"""Joint training, the upper bound: every stage trains on all skills learned so far."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from .base import Plugin, StageContext


@dataclass
class JointTraining(Plugin):
    kind: ClassVar[str] = "joint"
    main_option: ClassVar[str] = "joint"

    joint: bool = True

    def training_skills(self, ctx: StageContext, skills: tuple) -> tuple:
        return tuple(ctx.stage.learned) if self.joint else skills

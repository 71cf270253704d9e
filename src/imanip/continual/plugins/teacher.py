"""A frozen copy of the model as it was before a stage: what distillation and LwF learn from."""

from __future__ import annotations

import copy

from .base import Plugin, StageContext
from ...models.policy import VoxelPolicyModule


def make_teacher(module):
    """A frozen, eval-mode copy of ``module``'s policy, writing its logits under ``teacher_q``."""

    policy = copy.deepcopy(module.policy)
    for p in policy.parameters():
        p.requires_grad_(False)
    policy.eval()
    return VoxelPolicyModule(policy, out_prefix="teacher_q", features_key="teacher_features")


class TeacherPlugin(Plugin):
    """Keeps ``self.teacher``: the model before each incremental stage (``None`` in the
    base stage, where there is nothing to keep). Plugins that share one teacher per stage
    find it in ``ctx.shared["teacher"]``."""

    def start(self, config) -> None:
        self.teacher = None

    def before_stage(self, ctx: StageContext) -> None:
        if ctx.stage.index == 0:
            self.teacher = None
            return
        if "teacher" not in ctx.shared:
            ctx.shared["teacher"] = make_teacher(ctx.module)
        self.teacher = ctx.shared["teacher"]


#: which samples of a batch a teacher loss compares
TEACHER_SAMPLES = ("all", "old")


def check_samples(plugin: str, option: str, value: str) -> None:
    if value not in TEACHER_SAMPLES:
        raise ValueError(f"{plugin}: {option} must be one of {TEACHER_SAMPLES}, got {value!r}")


def compared_skills(ctx: StageContext, samples: str):
    """The skill ids a teacher loss compares: None for every sample, else the skills
    learned before the stage."""
    if samples == "all":
        return None
    return [ctx.skill_ids[s] for s in ctx.stage.learned if s not in ctx.stage.new]

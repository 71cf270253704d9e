"""Per-stage model hooks: grow the policy, freeze parameter groups, keep a teacher."""

from __future__ import annotations

import copy

from .methods import Method


def count_parameters(module) -> tuple[int, int]:
    params = list(module.parameters())
    return sum(p.numel() for p in params if p.requires_grad), sum(p.numel() for p in params)


def make_teacher(module):
    """A frozen copy of the model, writing its logits under ``teacher_q``."""
    from ..models.policy import VoxelPolicyModule

    policy = copy.deepcopy(module.policy)
    for p in policy.parameters():
        p.requires_grad_(False)
    policy.eval()
    return VoxelPolicyModule(policy, out_prefix="teacher_q", features_key="teacher_features")


def before_stage(module, method: Method, stage) -> None:
    """Expansion and freezing for ``stage`` (stage 0 only gets its prompts)."""
    if method.prompt_length:
        module.add_prompts(list(stage.new), method.prompt_length)
    if stage.index == 0:
        module.policy.freeze([g for g in module.policy.parameter_groups()], frozen=False)
        return
    if method.extend_dim:
        module.extend(method.extend_dim)
    groups = module.policy.parameter_groups()
    module.policy.freeze(list(groups), frozen=False)
    frozen = method.freeze_groups()
    unknown = [g for g in frozen if g not in groups]
    if unknown:
        raise ValueError(f"method {method.name}: unknown parameter groups {unknown}; the policy has {sorted(groups)}")
    if frozen:
        module.policy.freeze(list(frozen))

"""Freezing policies: which parameter groups stay fixed from the first incremental stage on.

The groups are the policy's (:data:`imanip.models.policy.PARAMETER_GROUPS`): ``encoder``,
``perceiver``, ``perceiver_extensions``, ``prompts``, ``prompts_old``, ``decoder``. A policy
is a name below or a tuple of group names.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Union

from ...models.policy import PARAMETER_GROUPS
from .base import Plugin, StageContext

FREEZE_POLICIES = {
    "none": (),
    "encoder": ("encoder",),
    "perceiver": ("perceiver",),
    "decoder": ("decoder",),
    # The paper's choice: train only the new prompts, the new W_Q/W_K columns and the decoder.
    "encoder+perceiver": ("encoder", "perceiver", "prompts_old"),
}


def freeze_groups(policy: Union[str, tuple]) -> tuple[str, ...]:
    """The parameter groups a freezing policy names (checked)."""
    if isinstance(policy, str):
        if policy not in FREEZE_POLICIES:
            raise ValueError(f"freeze: unknown freezing policy {policy!r}; choose one of {sorted(FREEZE_POLICIES)} "
                             "or a tuple of group names")
        return FREEZE_POLICIES[policy]
    unknown = [g for g in policy if g not in PARAMETER_GROUPS]
    if unknown:
        raise ValueError(f"freeze: unknown parameter group(s) {unknown} in freeze; the groups are {list(PARAMETER_GROUPS)}")
    return tuple(policy)


@dataclass
class Freeze(Plugin):
    kind: ClassVar[str] = "freeze"
    main_option: ClassVar[str] = "freeze"

    #: a key of :data:`FREEZE_POLICIES` or a tuple of parameter-group names
    freeze: Union[str, tuple] = "encoder+perceiver"

    def __post_init__(self):
        if isinstance(self.freeze, list):
            self.freeze = tuple(self.freeze)
        freeze_groups(self.freeze)

    @property
    def groups(self) -> tuple[str, ...]:
        return freeze_groups(self.freeze)

    def freeze_parameters(self, ctx: StageContext) -> None:
        if ctx.stage.index == 0 or not self.groups:
            return
        have = ctx.module.policy.parameter_groups()
        unknown = [g for g in self.groups if g not in have]
        if unknown:
            raise ValueError(f"freeze: the policy has no parameter groups {unknown}; it has {sorted(have)}")
        ctx.module.policy.freeze(list(self.groups))

"""Continual methods as compositions: replay, expansion, freezing, regularisation.

A :class:`Method` is plain data; the learner reads it stage by stage. Presets rebuild the
paper's methods, and any field can be changed in a recipe::

    m = imanip_method()                       # the paper's iManip
    m = replace(m, selector="herding")        # ... with herding replay instead
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Optional

from ..data.selectors import SELECTORS
from ..models.policy import PARAMETER_GROUPS

FREEZE_POLICIES = {
    "none": (),
    "encoder": ("encoder",),
    "perceiver": ("perceiver",),
    "decoder": ("decoder",),
    # The paper's choice: train only the new prompts, the new W_Q/W_K columns and the decoder.
    "encoder+perceiver": ("encoder", "perceiver", "prompts_old"),
}


@dataclass(frozen=True)
class Method:
    name: str
    #: exemplar selector name (see imanip.data.selectors), None for no replay
    selector: Optional[str] = None
    per_keyframe: int = 2
    memory_fraction: float = 0.5
    #: train on every learned skill's full data (the joint upper bound)
    joint: bool = False
    #: per-skill action prompts of this length, None for none
    prompt_length: Optional[int] = None
    #: extra W_Q/W_K columns per incremental stage (0: none)
    extend_dim: int = 0
    #: a key of FREEZE_POLICIES or a tuple of parameter-group names, from the first incremental stage on
    freeze: str | tuple = "none"
    distill_weight: float = 0.0
    lwf_weight: float = 0.0
    ewc_weight: float = 0.0
    extra: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        # Checked when the method is made (or replace()d), not after a base stage has trained.
        if self.selector is not None and self.selector not in SELECTORS:
            raise ValueError(f"method {self.name}: unknown selector {self.selector!r}; "
                             f"choose one of {sorted(SELECTORS)} or None")
        self.freeze_groups()
        if self.selector is not None and self.per_keyframe < 1:
            raise ValueError(f"method {self.name}: per_keyframe must be >= 1 with replay, got {self.per_keyframe}")
        if not 0.0 <= self.memory_fraction <= 1.0:
            raise ValueError(f"method {self.name}: memory_fraction must lie in [0, 1], got {self.memory_fraction}")
        if self.prompt_length is not None and self.prompt_length < 1:
            raise ValueError(f"method {self.name}: prompt_length must be >= 1 or None, got {self.prompt_length}")
        for key in ("extend_dim", "distill_weight", "lwf_weight", "ewc_weight"):
            if getattr(self, key) < 0:
                raise ValueError(f"method {self.name}: {key} must be >= 0, got {getattr(self, key)}")

    def freeze_groups(self) -> tuple[str, ...]:
        if isinstance(self.freeze, str):
            if self.freeze not in FREEZE_POLICIES:
                raise ValueError(f"method {self.name}: unknown freezing policy {self.freeze!r}; "
                                 f"choose one of {sorted(FREEZE_POLICIES)} or a tuple of group names")
            return FREEZE_POLICIES[self.freeze]
        unknown = [g for g in self.freeze if g not in PARAMETER_GROUPS]
        if unknown:
            raise ValueError(f"method {self.name}: unknown parameter group(s) {unknown} in freeze; "
                             f"the groups are {list(PARAMETER_GROUPS)}")
        return tuple(self.freeze)

    @property
    def needs_teacher(self) -> bool:
        return self.distill_weight > 0 or self.lwf_weight > 0


def finetune() -> Method:
    return Method("finetune")


def joint() -> Method:
    return Method("joint", joint=True)


def er() -> Method:
    return Method("er", selector="random")


def tib() -> Method:
    """The paper's traditional incremental baseline: herding replay (iCaRL) + distillation (EEIL)."""
    return Method("tib", selector="herding", distill_weight=0.01)


def ewc() -> Method:
    return Method("ewc", ewc_weight=100.0)


def lwf() -> Method:
    return Method("lwf", lwf_weight=1.0)


def imanip_method() -> Method:
    """iManip: temporal replay (2 per keyframe), Extendable PerceiverIO (prompts 16, d_new 8),
    encoder and old PerceiverIO frozen, distillation with lambda_dis = 0.01."""
    return Method(
        "imanip", selector="temporal", per_keyframe=2, prompt_length=16, extend_dim=8,
        freeze="encoder+perceiver", distill_weight=0.01,
    )


def r1() -> Method:
    return Method("r1")


def r2() -> Method:
    return Method("r2", selector="temporal")


def r3() -> Method:
    return replace(imanip_method(), name="r3", distill_weight=0.0)


PRESETS = {
    "finetune": finetune, "joint": joint, "er": er, "tib": tib, "ewc": ewc, "lwf": lwf,
    "imanip": imanip_method, "r1": r1, "r2": r2, "r3": r3,
}


def preset(name: str) -> Method:
    if name not in PRESETS:
        raise ValueError(f"unknown method {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]()

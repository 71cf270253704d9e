"""Growing the Extendable PerceiverIO: skill-specific action prompts and W_Q/W_K columns.

Growth leaves every output as it was: a new prompt's gate and the new W_K columns start at
zero. Training then moves them, and, as the paper has it, every sample reads every prompt and
every column, so the old skills' outputs move with them; under skill heads the stage's growth
is the new skills' own and only their samples read it (``SkillHeads.own_growth``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from .base import Plugin, StageContext


@dataclass
class Prompts(Plugin):
    """Action prompts of ``prompt_length`` tokens for each stage's new skills (base stage included)."""

    kind: ClassVar[str] = "prompts"
    main_option: ClassVar[str] = "prompt_length"

    prompt_length: int = 16

    def __post_init__(self):
        if self.prompt_length < 1:
            raise ValueError(f"prompts: prompt_length must be >= 1 (or None for no prompts), got {self.prompt_length}")

    def grow(self, ctx: StageContext) -> None:
        ctx.module.add_prompts(list(ctx.stage.new), self.prompt_length)


@dataclass
class Extension(Plugin):
    """``extend_dim`` extra W_Q/W_K columns in every attention layer, per incremental stage."""

    kind: ClassVar[str] = "extension"
    main_option: ClassVar[str] = "extend_dim"

    extend_dim: int = 8

    def __post_init__(self):
        if self.extend_dim < 1:
            raise ValueError(f"extension: extend_dim must be >= 1 (or 0 for none), got {self.extend_dim}")

    def grow(self, ctx: StageContext) -> None:
        if ctx.stage.index > 0:
            ctx.module.extend(self.extend_dim)

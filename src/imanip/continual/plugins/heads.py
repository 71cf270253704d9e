"""Per-skill decoders (beyond the paper): each incremental stage's new skills get their own.

With the encoder and the PerceiverIO frozen, iManip still trains the shared action decoder,
and on a shared base that alone erases an old skill within a hundred steps
(``docs/results/continual/``). Here the shared decoder and earlier skills' heads are frozen
from the first incremental stage on, and each new skill decodes through a copy of the shared
decoder, chosen per sample by its instruction (:meth:`VoxelPolicy.add_heads`). The stage's
growth becomes the new skills' own as well (``own_growth``, on by default): their prompts and
the stage's W_Q/W_K columns are read by their samples only
(:meth:`VoxelPolicy.own_growth`), so no old skill's output moves, in any number of stages,
whatever the other plugins train.

Routing needs each skill's instructions: the ones its demos use, and every variation's
instruction from the suite (``instruction_for``), so evaluation episodes find their head.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import ClassVar

from .base import Plugin, StageContext


def skill_instructions(skill: str, dataset=None) -> list[str]:
    """Every instruction a skill's samples and episodes use."""
    texts = set()
    if dataset is not None:
        texts.update(str(t) for t in dataset.meta.get("instructions", []))
    try:
        from ...registry import skills as registered

        cls = registered().classes.get(skill)
    except ValueError as exc:
        # The demos' instructions still route; an evaluation episode of a variation the demos
        # never used would reach the shared parts instead of the skill's head.
        warnings.warn(f"heads: {skill}: the suite's instructions are unavailable ({exc}); routing by the "
                      f"demos' {len(texts)} instructions only", RuntimeWarning, stacklevel=2)
        cls = None
    if cls is not None:
        texts.update(cls.instruction_for(v) for v in range(len(cls.variations())))
    return sorted(texts)


def routing_tables(ctx, routed) -> tuple[dict, dict]:
    """``({new skill: its instructions}, {other learned skill without parts of its own: its
    instructions})`` for a stage that gives its new skills parts of their own; ``routed``: the
    skills that have such parts already (their instructions are taken)."""
    table = {s: skill_instructions(s, ctx.datasets.get(s)) for s in ctx.stage.new}
    others = {s: skill_instructions(s, ctx.datasets.get(s)) for s in ctx.stage.learned
              if s not in table and s not in routed}
    return table, others


#: head_parts -> VoxelPolicy.add_heads's parts
HEAD_PARTS = {"decoder": ("decoder",), "encoder+decoder": ("decoder", "encoder"),
              "language+decoder": ("decoder", "language"), "encoder+language+decoder": ("decoder", "encoder", "language"),
              "film+encoder+decoder": ("decoder", "encoder", "film"),
              "film+encoder+language+decoder": ("decoder", "encoder", "language", "film")}


@dataclass
class SkillHeads(Plugin):
    kind: ClassVar[str] = "heads"
    main_option: ClassVar[str] = "skill_heads"

    skill_heads: bool = True
    #: what each new skill gets a copy of: "decoder"; "encoder+decoder" (the voxel UNet and
    #: patch embedding too, so its features can adapt); "language+decoder" (its own word
    #: embeddings: a base that never saw a word leaves it random and frozen otherwise);
    #: "encoder+language+decoder"; "film+..." also conditions the encoder copy on the instruction
    #: (zero-initialised FiLM after each UNet block: its features can single out the object the
    #: words name before the PerceiverIO mixes the scene). The PerceiverIO stays shared.
    head_parts: str = "decoder"
    #: the stage's new prompts and W_Q/W_K columns are read by its new skills' samples only
    #: (false: by every sample, as the paper has it, which moves the old skills' outputs)
    own_growth: bool = True

    def __post_init__(self):
        if not isinstance(self.skill_heads, bool):
            raise ValueError(f"heads: skill_heads must be true or false, got {self.skill_heads!r}")
        if not isinstance(self.own_growth, bool):
            raise ValueError(f"heads: own_growth must be true or false, got {self.own_growth!r}")
        if self.head_parts not in HEAD_PARTS:
            raise ValueError(f"heads: head_parts must be one of {sorted(HEAD_PARTS)}, got {self.head_parts!r}")

    def before_stage(self, ctx: StageContext) -> None:
        # what the stage grows is what the model has beyond this (grow hooks of any order)
        policy = ctx.module.policy
        self._before = (set(policy.perceiver.prompts), policy.perceiver.extension_blocks)

    def grow(self, ctx: StageContext) -> None:
        if ctx.stage.index == 0:
            return
        policy = ctx.module.policy
        table, others = routing_tables(ctx, policy.heads)
        policy.add_heads(table, HEAD_PARTS[self.head_parts], others=others)
        ctx.log(f"heads: copies of the {self.head_parts} for {list(table)} "
                f"({sum(len(v) for v in table.values())} instructions)")

    def freeze_parameters(self, ctx: StageContext) -> None:
        if ctx.stage.index == 0:
            return
        policy = ctx.module.policy
        if self.own_growth:
            # after every plugin's grow: whatever this stage added becomes its new skills' own
            prompts_before, blocks_before = self._before
            prompts = [s for s in policy.perceiver.prompts if s not in prompts_before]
            strangers = [s for s in prompts if s not in ctx.stage.new]
            if strangers:
                raise ValueError(f"heads: this stage grew prompts for {strangers}, which are not its new skills "
                                 f"{list(ctx.stage.new)} and have no heads to route them")
            blocks = list(range(blocks_before, policy.perceiver.extension_blocks))
            if prompts or blocks:
                policy.own_growth(list(ctx.stage.new), prompts, blocks)
        policy.freeze(["decoder", "heads_old"])

"""Per-skill decoders (beyond the paper): each incremental stage's new skills get their own.

With the encoder and the PerceiverIO frozen, iManip still trains the shared action decoder,
and on a shared base that alone erases an old skill within a hundred steps
(``docs/results/continual/``). Here the shared decoder and earlier skills' heads are frozen
from the first incremental stage on, and each new skill decodes through a copy of the shared
decoder, chosen per sample by its instruction (:meth:`VoxelPolicy.add_heads`). What old
skills' samples read is then only what the other plugins leave trainable (the new prompts
and W_Q/W_K columns, which replay and distillation keep in check); with neither, an old
skill's outputs do not change at all.

Routing needs each skill's instructions: the ones its demos use, and every variation's
instruction from the suite (``instruction_for``), so evaluation episodes find their head.
"""

from __future__ import annotations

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
    except ValueError:  # no importable suite: the demos' instructions are all there is
        cls = None
    if cls is not None:
        texts.update(cls.instruction_for(v) for v in range(len(cls.variations())))
    return sorted(texts)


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

    def __post_init__(self):
        if not isinstance(self.skill_heads, bool):
            raise ValueError(f"heads: skill_heads must be true or false, got {self.skill_heads!r}")
        if self.head_parts not in HEAD_PARTS:
            raise ValueError(f"heads: head_parts must be one of {sorted(HEAD_PARTS)}, got {self.head_parts!r}")

    def grow(self, ctx: StageContext) -> None:
        if ctx.stage.index == 0:
            return
        table = {s: skill_instructions(s, ctx.datasets.get(s)) for s in ctx.stage.new}
        ctx.module.policy.add_heads(table, HEAD_PARTS[self.head_parts])
        ctx.log(f"heads: copies of the {self.head_parts} for {list(table)} "
                f"({sum(len(v) for v in table.values())} instructions)")

    def freeze_parameters(self, ctx: StageContext) -> None:
        if ctx.stage.index > 0:
            ctx.module.policy.freeze(["decoder", "heads_old"])

"""Instruction guidance: decode the translation heatmap by what the instruction adds.

A policy trained on one variation per scene reads its instruction weakly: swapping the
instruction moves few argmaxes, yet the heatmaps under two instructions still differ,
and the difference points at the object the instruction names. Guidance (as
classifier-free guidance does for diffusion models, and contrastive decoding for language
models) scores each voxel by

    log p(v | c) + weight * (log p(v | c) - log p(v))

with ``p(v) = mean over the skill's instructions c' of p(v | c')``, the heatmap the
policy gives when it does not know which variation is meant. Where every instruction
agrees (grasping close_jar's lid, whatever the colour) the log-ratio is flat and the
argmax stays; where they part, the voxel the instruction favours gains. Voxels whose own
probability is below ``plausibility`` times the best are left out (Li et al. 2023's
plausibility constraint), so the ratio cannot promote a voxel the policy itself finds
unlikely. Only the translation head is guided; with ``local_features`` the other heads
are read at the guided voxel.

The price is one forward pass over all the skill's instructions at every keyframe
(batched; close_jar's 20 colours made its episodes about 5x slower), and with fallback
decoding one more per ranked alternative. Voxels left out are ``-inf``, so fallback
decoding may find fewer than ``k`` alternatives. Evaluation only; the wrapped module may
be a policy or an ensemble.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import torch
from tensordict import NonTensorStack, TensorDictBase

from ..data.batches import instruction_list
from ..files import DataFileError
from ..models.policy import HEAD_TARGET_KEY
from ..models.voxelizer import argmax_voxel
from ..models.wrapper import PolicyWrapper
from ..objectives.instruction_contrast import alternative_instructions
from .ensemble import mixture_logits


def skill_instructions(skills: Sequence[str]) -> dict[str, list[str]]:
    """``{skill: the instruction of each of its variations}`` from the suite."""
    from ..registry import skills as suite

    out = {}
    for skill in skills:
        cls = suite().skill_class(skill)
        out[skill] = [cls.instruction_for(v) for v in range(cls.num_variations())]
    return out


def instruction_sets(by_skill: Mapping[str, Sequence[str]]) -> dict[str, list[str]]:
    """``{instruction: every distinct instruction of its skill(s), itself included}``."""
    return {t: sorted([t, *others]) for t, others in alternative_instructions(by_skill).items()}


class InstructionGuidance(PolicyWrapper):
    """``module`` (a policy or :class:`~imanip.evaluation.ensemble.PolicyEnsemble`) with its
    translation heatmap guided by the instruction (module doc).

    Args:
        module: what predicts; its reads and writes are this module's.
        instructions: ``{skill: [instruction of each variation]}``
            (:func:`skill_instructions`); a sample whose instruction is not among them, or
            whose skill has one instruction, is decoded unguided.
        weight: how far the log-ratio moves the heatmap (0: unguided).
        plausibility: voxels below this share of the best voxel's probability cannot win.
    """

    state_key = "guided"

    def __init__(self, module, instructions: Mapping[str, Sequence[str]], weight: float = 1.0,
                 plausibility: float = 0.1):
        super().__init__()
        if not (isinstance(weight, (int, float)) and math.isfinite(weight) and weight >= 0):
            raise ValueError(f"InstructionGuidance: weight must be a finite number >= 0, got {weight!r}")
        if not (isinstance(plausibility, (int, float)) and 0 < plausibility <= 1):
            raise ValueError(f"InstructionGuidance: plausibility must be in (0, 1], got {plausibility!r}")
        if isinstance(module, InstructionGuidance):
            raise ValueError("InstructionGuidance: the module is guided already")
        self.module = module
        self.instructions = {str(k): [str(t) for t in v] for k, v in instructions.items()}
        self.sets = instruction_sets(self.instructions)
        self.weight, self.plausibility = float(weight), float(plausibility)
        self.in_keys, self.out_keys = list(module.in_keys), list(module.out_keys)
        self.q_keys = dict(module.q_keys)
        self.features_key = module.features_key
        self.instruction_key = getattr(module, "instruction_key", "instruction")
        super().train(False)

    @property
    def policy(self):
        return self.module.policy

    def state(self, member_state) -> dict:
        return dict(module=member_state(self.module), instructions={k: list(v) for k, v in self.instructions.items()},
                    weight=self.weight, plausibility=self.plausibility)

    @classmethod
    def from_state(cls, state, build, source: str) -> "InstructionGuidance":
        if not isinstance(state, dict) or any(k not in state for k in ("module", "instructions", "weight",
                                                                       "plausibility")):
            raise DataFileError(f"{source}: a guided policy state needs module, instructions, weight, plausibility")
        if not isinstance(state["instructions"], dict) or not all(
                isinstance(v, (list, tuple)) for v in state["instructions"].values()):
            raise DataFileError(f"{source}: a guided policy state's instructions must map each skill to a list")
        inner = build(state["module"], source)
        try:
            return cls(inner, state["instructions"], state["weight"], state["plausibility"])
        except ValueError as exc:
            raise DataFileError(f"{source}: {exc}") from None

    def train(self, mode: bool = True):
        if mode:
            raise RuntimeError("InstructionGuidance is for evaluation: train the policy it wraps")
        return super().train(False)

    def _guided_row(self, row: TensorDictBase, text: str) -> TensorDictBase:
        """One sample (batch of one) -> its outputs with the heatmap guided."""
        texts = self.sets.get(text, [text])
        if len(texts) < 2 or self.weight == 0:
            return self.module(row)
        copies = row.expand(len(texts)).clone()
        copies[self.instruction_key] = NonTensorStack.from_list(texts)
        out = self.module(copies)
        trans_key = self.q_keys["trans"]
        logits = out.get(trans_key)
        own = texts.index(text)
        v = logits.shape[-1]
        flat = logits.float().reshape(len(texts), -1).log_softmax(-1)
        cond = flat[own]
        marginal = mixture_logits(list(flat), dims=1)
        guided = cond + self.weight * (cond - marginal)
        guided = guided.masked_fill(cond < cond.max() + math.log(self.plausibility), float("-inf"))
        guided = guided.reshape(1, v, v, v)
        result = out[own: own + 1]
        if self.policy.config.local_features and HEAD_TARGET_KEY not in row.keys(True):
            chosen = argmax_voxel(guided)
            if not torch.equal(chosen, argmax_voxel(logits[own: own + 1])):
                result = self.module(row.clone(False).set(HEAD_TARGET_KEY, chosen))
        result.set(trans_key, guided)
        return result

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        unbatched = td.batch_dims == 0
        batch = td.unsqueeze(0) if unbatched else td
        texts = instruction_list(batch, self.instruction_key)
        rows = [self._guided_row(batch[i: i + 1], t) for i, t in enumerate(texts)]
        for key in [*self.q_keys.values(), self.features_key]:
            value = torch.cat([r.get(key).float() for r in rows])
            td.set(key, value[0] if unbatched else value)
        return td

"""Instruction contrast: the demonstrated target should become unlikely under another
instruction of the same skill.

With one variation per scene, every training layout is seen with one instruction only, so
the layout alone identifies the demo and its targets: the action loss can be driven to
zero without reading the instruction, and on a new layout the policy then guesses which
object is meant. Paired demos (the same layout in two variations) make the instruction
necessary, at the price of layouts. This loss gets the negative half of a pair for free:
the same observation with another instruction of its skill (drawn from the instructions
the skill's demos use) is scored by the policy, and the probability that it still sends
the tool to the demonstrated target is penalised (unlikelihood, Welleck et al. 2020):

    loss_contrast = weight * mean over samples of -log(1 - p_other(target))

where ``p_other(target)`` is the translation head's probability of the target voxel (with
``trans_sigma`` > 0: its probabilities weighted by the action loss's Gaussian scaled to 1
at the target, so near misses count in part).

The penalty is wrong wherever the target does not depend on the instruction: close_jar's
lid is grasped whatever the jar's colour, and another colour may name the scene's other
jar, for which grasping the lid is right too. It teaches the policy to check the
instruction against the scene before it commits to an object, at the price of such
samples; measured on five skills in docs/results.md ("Instruction contrast").

The second forward pass runs over the contrasted samples only (at most ``samples`` of each
batch, drawn at random among those whose instruction has an alternative).
"""

from __future__ import annotations

from typing import Mapping, Optional, Sequence

import torch
from tensordict import NonTensorStack, TensorDict, TensorDictBase
from torchrl.objectives import LossModule

from ..data.batches import instruction_list
from ..models.voxelizer import flat_voxel_index
from .soft_targets import check_sigma, voxel_target


def alternative_instructions(instructions_by_skill: Mapping[str, Sequence[str]]) -> dict[str, list[str]]:
    """``{instruction: the other instructions of its skill}`` from each skill's demo
    instructions; an instruction shared by two skills gets the union of their others."""

    out: dict[str, set] = {}
    for skill, texts in instructions_by_skill.items():
        distinct = sorted(set(texts))
        for t in distinct:
            out.setdefault(t, set()).update(o for o in distinct if o != t)
    return {t: sorted(others) for t, others in out.items()}


def dataset_alternatives(datasets) -> dict[str, list[str]]:
    """:func:`alternative_instructions` over the instructions the datasets' samples use,
    grouped by each dataset's skill (several datasets of one skill pool theirs)."""

    used: dict = {}
    for ds in datasets:
        used.setdefault(ds.skill, []).extend(ds.instructions_for(ds.data.get("episode").reshape(-1)))
    return alternative_instructions(used)


class InstructionContrastLoss(LossModule):
    """Unlikelihood of the demonstrated target under a swapped instruction (module doc).

    Args:
        actor_network: the policy module (as :class:`KeyframeActionLoss`'s).
        alternatives: ``{instruction: [other instructions of its skill]}``
            (:func:`alternative_instructions`); samples whose instruction has none are
            left out.
        weight: the term's weight.
        trans_sigma: as :class:`KeyframeActionLoss`'s (voxels; 0: the target voxel only).
        samples: contrast at most this many samples of each batch (drawn at random among
            the eligible ones); None: all.
        seed: the stream the rows and the swapped instructions are drawn from (saved with
            the trainer, per rank).
    """

    def __init__(self, actor_network, alternatives: Mapping[str, Sequence[str]], weight: float = 1.0,
                 trans_sigma: float = 0.0, samples: Optional[int] = None, seed: int = 0):
        super().__init__()
        if not (float(weight) >= 0):
            raise ValueError(f"InstructionContrastLoss: weight must be >= 0, got {weight!r}")
        if samples is not None and int(samples) < 1:
            raise ValueError(f"InstructionContrastLoss: samples must be >= 1 or None, got {samples!r}")
        self.alternatives = {str(k): [str(t) for t in v] for k, v in alternatives.items()}
        if not any(self.alternatives.values()):
            raise ValueError("InstructionContrastLoss: no instruction has an alternative (every skill's demos "
                             "use one instruction); there is nothing to contrast")
        self.weight = float(weight)
        self.trans_sigma = check_sigma(trans_sigma, "InstructionContrastLoss: trans_sigma")
        self.samples = None if samples is None else int(samples)
        self.actor_network = actor_network
        self.generator = torch.Generator().manual_seed(int(seed))

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def trainer_state(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_trainer_state(self, state: dict) -> None:
        self.generator.set_state(state["generator"])

    def _swap(self, texts: list[str]) -> tuple[list[int], list[str]]:
        eligible = [i for i, t in enumerate(texts) if self.alternatives.get(t)]
        if self.samples is not None and len(eligible) > self.samples:
            # at random: a mixed batch puts one source's rows first (replay after the new data)
            pick = torch.randperm(len(eligible), generator=self.generator)[: self.samples]
            eligible = sorted(eligible[int(j)] for j in pick)
        swapped = []
        for i in eligible:
            others = self.alternatives[texts[i]]
            swapped.append(others[int(torch.randint(len(others), (1,), generator=self.generator))])
        return eligible, swapped

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        texts = instruction_list(tensordict)
        rows, swapped = self._swap(texts)
        # A batch without a contrastable sample still runs the second forward (on its first
        # row, weighted 0): under DDP every rank must run as many forwards, each one syncs
        # the buffers.
        scale = self.weight if rows else 0.0
        if not rows:
            rows, swapped = [0], [texts[0]]
        part = tensordict.select("obs", ("action", "trans_idx"))[torch.tensor(rows)]
        part["instruction"] = NonTensorStack.from_list(swapped)
        out = self.actor_network(part)
        logits = out.get(("q", "trans"))
        b, v = logits.shape[0], logits.shape[1]
        logits = logits.reshape(b, -1).float()
        trans_idx = out.get(("action", "trans_idx")).round().long()
        if self.trans_sigma > 0:
            w = voxel_target(trans_idx, v, self.trans_sigma)
            w = w / w.amax(-1, keepdim=True)
        else:
            w = torch.zeros_like(logits).scatter_(1, flat_voxel_index(trans_idx, v)[:, None], 1.0)
        # log(1 - p) = logsumexp(logits + log(1 - w)) - logsumexp(logits): exact where p is
        # near 1 (the case the loss is for), where -log1p(-p) would need a clamp that kills
        # the gradient
        log_rest = torch.logsumexp(logits + torch.log1p(-w.clamp(max=1.0)), -1) - torch.logsumexp(logits, -1)
        p = 1.0 - log_rest.exp()
        loss = -log_rest
        return TensorDict({"loss_contrast": scale * loss.mean(),
                           "contrast_p": (p.detach().mean() if scale else p.new_zeros(()))}, [])

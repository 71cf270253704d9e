"""Several trained policies acting as one: the mixture of their action distributions.

Policies trained from other seeds on the same data agree offline and still part closed
loop (two runs of one recipe, equal held-out match, ended 9.6 points apart): each makes
its own mistakes on states the demonstrations never showed. Averaging their
distributions keeps what they agree on and lets a confident majority outvote one
member's error, the usual gain of a deep ensemble, paid for with one forward pass per
member at every keyframe (training is independent, so the members can be trained in
parallel or at different times).

Every head is combined as a mixture: the output logits are ``log(mean_m softmax(l_m))``,
so an argmax, a softmax and a cross-entropy on them read the averaged probabilities. The
sub-voxel offset map is averaged. With ``local_features`` the rotation, gripper and
collision heads of each member read the features at one voxel: the members first score
the heatmap, the mixture picks its argmax, and each member whose own argmax is another
voxel is asked again at that one (a :data:`~imanip.models.policy.HEAD_TARGET_KEY` in the
input is honoured instead, as a single policy does).
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import torch
from tensordict import TensorDictBase
from torch import Tensor, nn

from ..files import DataFileError
from ..models.policy import HEAD_TARGET_KEY, VoxelPolicyModule
from ..models.voxelizer import argmax_voxel
from ..models.wrapper import PolicyWrapper

#: config fields the members must share: they fix what an action means
#: (and where the heads read their features: callers take it from the first member)
SHARED_FIELDS = ("scene_bounds", "voxel_size", "rotation_resolution", "proprio_dim", "local_features")


def mixture_logits(logits: Sequence[Tensor], dims: int) -> Tensor:
    """``log(mean softmax)`` of equally shaped logits over their last ``dims`` dimensions."""
    stacked = torch.stack([t.float() for t in logits])
    shape = stacked.shape
    flat = stacked.reshape(*shape[: stacked.dim() - dims], -1)
    mixed = torch.logsumexp(flat.log_softmax(-1), dim=0) - math.log(len(logits))
    return mixed.reshape(shape[1:])


def _plain(value):
    return tuple(value) if isinstance(value, (list, tuple)) else value


class PolicyEnsemble(PolicyWrapper):
    """:class:`~imanip.models.policy.VoxelPolicyModule` members behind one module with its
    reads and writes (``("q", head)`` logits, ``"features"``).

    ``policy`` is the first member's :class:`~imanip.models.policy.VoxelPolicy`: callers
    read the configuration every member shares (bounds, grid, rotation bins) from it.
    ``features`` is the first member's, as distillation losses expect one network's.
    Evaluation only: training an ensemble means training its members.
    """

    state_key = "ensemble"

    def __init__(self, members: Sequence[VoxelPolicyModule], names: Optional[Sequence[str]] = None):
        super().__init__()
        members = list(members)
        names = [f"member {i}" for i in range(len(members))] if names is None else [str(n) for n in names]
        if len(names) != len(members):
            raise ValueError(f"PolicyEnsemble: {len(names)} names for {len(members)} members")
        if len(members) < 2:
            raise ValueError(f"PolicyEnsemble: needs at least two policies, got {len(members)}")
        for i, m in enumerate(members):
            if isinstance(m, PolicyEnsemble) or not isinstance(m, VoxelPolicyModule):
                raise ValueError(f"PolicyEnsemble: {names[i]} is a {type(m).__name__}, not a VoxelPolicyModule")
        first = members[0].policy.config
        for i, m in enumerate(members[1:], 1):
            cfg = m.policy.config
            for name in SHARED_FIELDS:
                a, b = _plain(getattr(first, name)), _plain(getattr(cfg, name))
                if a != b:
                    raise ValueError(f"PolicyEnsemble: {names[i]} has {name}={b!r}, {names[0]} has {a!r}: "
                                     "their actions would not mean the same")
            if m.q_keys != members[0].q_keys:
                raise ValueError(f"PolicyEnsemble: {names[i]} writes heads {sorted(m.q_keys)}, "
                                 f"{names[0]} {sorted(members[0].q_keys)}")
        self.members = nn.ModuleList(members)
        self.in_keys = list(members[0].in_keys)
        self.q_keys = dict(members[0].q_keys)
        self.features_key = members[0].features_key
        self.instruction_key = members[0].instruction_key
        self.out_keys = list(members[0].out_keys)
        super().train(False)

    @property
    def policy(self):
        return self.members[0].policy

    def state(self, member_state) -> list:
        return [member_state(m) for m in self.members]

    @classmethod
    def from_state(cls, state, build, source: str) -> "PolicyEnsemble":
        if not isinstance(state, list) or len(state) < 2:
            raise DataFileError(f"{source}: an ensemble state needs a list of at least two policy states")
        members = [build(m, f"{source} (member {i})") for i, m in enumerate(state)]
        try:
            return cls(members)
        except ValueError as exc:
            raise DataFileError(f"{source}: {exc}") from None

    def train(self, mode: bool = True):
        if mode:
            raise RuntimeError("PolicyEnsemble is for evaluation: train its members one by one")
        return super().train(False)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        given = HEAD_TARGET_KEY in td.keys(True)
        local = self.policy.config.local_features  # shared by every member
        outs = [m(td.clone(False)) for m in self.members]
        trans_key = self.q_keys["trans"]
        trans = mixture_logits([o.get(trans_key) for o in outs], dims=3)
        if local and not given:
            unbatched = trans.dim() == 3
            chosen = argmax_voxel(trans.unsqueeze(0) if unbatched else trans)
            target = chosen[0] if unbatched else chosen
            for i, (m, o) in enumerate(zip(self.members, outs)):
                own = o.get(trans_key)
                own = argmax_voxel(own.unsqueeze(0) if unbatched else own)
                if not torch.equal(own, chosen):
                    outs[i] = m(td.clone(False).set(HEAD_TARGET_KEY, target))
        td.set(trans_key, trans)
        for name, key in self.q_keys.items():
            if name == "trans":
                continue
            values = [o.get(key) for o in outs]
            td.set(key, torch.stack([v.float() for v in values]).mean(0) if name == "offset"
                   else mixture_logits(values, dims=1))
        td.set(self.features_key, outs[0].get(self.features_key))
        return td

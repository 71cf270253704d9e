"""Keyframe balancing, once: a TorchRL sampler over any storage of keyframe samples.

Demo augmentation stores many frames on the way to a keyframe and one before a gripper
toggle, and skills differ in length, so uniform batches under-train exactly the keyframes
where the arm stands still: a policy that never learned "now open the gripper" repeats its
last keyframe until the episode runs out. With ``balance="keyframe"`` every skill
(``skill_id``) is drawn equally often and, within a skill, every keyframe index; with
``keyframe_share`` a share of each keyframe index's draws goes to its keyframe observations
(``is_keyframe_obs``, the state a closed-loop rollout stands in). ``balance="uniform"``
draws every stored sample equally.

With ``arrival_radius`` (metres) a demo-augmentation frame whose tool already stands within
that distance of its target keyframe is never drawn. Such a frame shows the robot where the
next keyframe observation shows it, with the gripper already toggled, yet is labelled with
the keyframe it stands at while the keyframe observation is labelled with the next one; the
two differ in the timestep feature alone. Trained on both, the policy learns to predict the
pose it stands at, and in closed loop it stops there ("stuck"). Keyframe observations are
always kept.

The datasets' batches, the replay memory and whatever a recipe builds use this sampler (or
any other TorchRL ``Sampler``). Only the group columns are read from the storage, never
images, and only when the storage has grown since the last draw.
"""

from __future__ import annotations

from typing import Optional

import torch
from torchrl.data.replay_buffers.samplers import Sampler

from ..observation import TCP_SLICE

BALANCES = ("keyframe", "uniform")


class KeyframeSampler(Sampler):
    def __init__(self, balance: str = "keyframe", keyframe_share: Optional[float] = None, seed: int = 0,
                 arrival_radius: Optional[float] = None):
        super().__init__()
        if arrival_radius is not None and not float(arrival_radius) > 0.0:
            raise ValueError(f"KeyframeSampler: arrival_radius must be > 0 metres, got {arrival_radius!r}")
        if balance not in BALANCES:
            raise ValueError(f"KeyframeSampler: balance must be one of {BALANCES}, got {balance!r}")
        if keyframe_share is not None:
            if balance != "keyframe":
                raise ValueError("KeyframeSampler: keyframe_share needs balance='keyframe'")
            if not 0.0 < float(keyframe_share) < 1.0:
                raise ValueError(f"KeyframeSampler: keyframe_share must lie in (0, 1), got {keyframe_share!r}")
        self.balance = balance
        self.keyframe_share = None if keyframe_share is None else float(keyframe_share)
        self.arrival_radius = None if arrival_radius is None else float(arrival_radius)
        self.generator = torch.Generator().manual_seed(int(seed))
        self._cached_len = -1
        self._weights: Optional[torch.Tensor] = None

    # -- weights ----------------------------------------------------------------------------
    def weights(self, storage) -> torch.Tensor:
        """The probability of drawing each stored sample (sums to 1)."""
        n = len(storage)
        if n != self._cached_len:
            self._weights = self._compute(storage, n) if n else None
            self._cached_len = n
        return self._weights

    def _column(self, rows, key, n: int, needed_by: str = "") -> torch.Tensor:
        if key not in rows.keys(include_nested=True):
            why = needed_by or f"balance={self.balance!r}" + (", keyframe_share" if key == "is_keyframe_obs" else "")
            raise KeyError(f"KeyframeSampler: stored samples lack {key!r} (needed by {why})")
        return torch.as_tensor(rows.get(key)).reshape(n, -1).squeeze(-1)

    def arrived(self, rows, n: int) -> torch.Tensor:
        """(n,) True for demo-augmentation frames within ``arrival_radius`` of their target."""
        if self.arrival_radius is None:
            return torch.zeros(n, dtype=torch.bool)
        at_key = self._column(rows, "is_keyframe_obs", n, "arrival_radius").bool()
        tool = self._column(rows, ("obs", "low_dim"), n, "arrival_radius")[:, TCP_SLICE[0]:TCP_SLICE[1]]
        target = self._column(rows, ("action", "position"), n, "arrival_radius")
        return ~at_key & ((tool.double() - target.double()).norm(dim=-1) < self.arrival_radius)

    def _compute(self, storage, n: int) -> torch.Tensor:
        rows = storage[:n]
        keep = ~self.arrived(rows, n)
        if self.balance == "uniform":
            return keep.double() / keep.sum()
        skill = self._column(rows, "skill_id", n).long()
        keyframe = self._column(rows, "keyframe_idx", n).long()
        at_key = self._column(rows, "is_keyframe_obs", n).bool() if self.keyframe_share is not None else None
        weights = torch.zeros(n, dtype=torch.float64)
        skills = skill.unique()
        for s in skills.tolist():
            members = torch.nonzero((skill == s) & keep).squeeze(-1)
            _, group, counts = torch.unique(keyframe[members], return_inverse=True, return_counts=True)
            g = len(counts)
            if at_key is None:
                w = 1.0 / (counts[group].double() * g)
            else:
                w = self._share(at_key[members], group, g)
            weights[members] = w / len(skills)
        return weights

    def _share(self, at_key: torch.Tensor, group: torch.Tensor, n_groups: int) -> torch.Tensor:
        """Weights summing to 1/n_groups per group, ``keyframe_share`` of it on the group's
        keyframe observations (a group with only one kind keeps it all)."""
        n_key = torch.zeros(n_groups, dtype=torch.float64).index_add_(0, group, at_key.double())
        n_other = torch.bincount(group, minlength=n_groups).double() - n_key
        share = torch.full((n_groups,), self.keyframe_share, dtype=torch.float64)
        share = torch.where(n_other == 0, torch.ones_like(share), torch.where(n_key == 0, torch.zeros_like(share), share))
        w_key = share / n_key.clamp(min=1)
        w_other = (1 - share) / n_other.clamp(min=1)
        return torch.where(at_key, w_key[group], w_other[group]) / n_groups

    # -- the Sampler interface --------------------------------------------------------------
    def sample(self, storage, batch_size: int):
        weights = self.weights(storage)
        if weights is None:
            raise RuntimeError("KeyframeSampler: cannot sample from an empty storage")
        index = torch.multinomial(weights, int(batch_size), replacement=True, generator=self.generator)
        return index, {}

    def extend(self, index) -> None:
        self._cached_len = -1

    def add(self, index) -> None:
        self._cached_len = -1

    def _empty(self) -> None:
        self._cached_len = -1
        self._weights = None

    def update_priority(self, *args, **kwargs) -> None:
        pass

    def reseed(self, seed: int) -> None:
        self.generator.manual_seed(int(seed))

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state_dict: dict) -> None:
        self.generator.set_state(state_dict["generator"])

    def dumps(self, path) -> None:
        raise NotImplementedError("KeyframeSampler: its state is the generator, saved with state_dict()")

    def loads(self, path) -> None:
        raise NotImplementedError("KeyframeSampler: its state is the generator, loaded with load_state_dict()")

    def __repr__(self) -> str:
        return (f"KeyframeSampler(balance={self.balance!r}, keyframe_share={self.keyframe_share}, "
                f"arrival_radius={self.arrival_radius})")

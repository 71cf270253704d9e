"""A TorchRL sampler that draws equal counts per (skill, keyframe index) group.

Replay memories are skewed: a skill's early keyframes have more augmentation frames than
its last one, and skills differ in length. Sampling each group equally keeps every step
of every old skill in the batches, which is the point of temporal replay.

Only the group columns are read from the storage (never images), and only when the
storage has grown since the last draw.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Sequence

import torch
from torchrl.data.replay_buffers.samplers import Sampler


class KeyframeBalancedSampler(Sampler):
    def __init__(self, group_keys: Sequence[str] = ("skill_id", "keyframe_idx"), seed: int = 0):
        super().__init__()
        self.group_keys = tuple(group_keys)
        self.generator = torch.Generator().manual_seed(seed)
        self._cached_len = -1
        self._groups: list[torch.Tensor] = []

    def _refresh(self, storage) -> None:
        n = len(storage)
        if n == self._cached_len:
            return
        data = storage[: n] if n else None
        if n == 0:
            self._groups = []
        else:
            cols = []
            for key in self.group_keys:
                if key not in data.keys():
                    raise KeyError(f"KeyframeBalancedSampler: stored samples lack the group key {key!r}")
                cols.append(data.get(key).reshape(n).long())
            keys = torch.stack(cols, dim=-1)
            uniq, inverse = torch.unique(keys, dim=0, return_inverse=True)
            self._groups = [torch.nonzero(inverse == g).squeeze(-1) for g in range(len(uniq))]
        self._cached_len = n

    def groups(self, storage) -> list[torch.Tensor]:
        self._refresh(storage)
        return self._groups

    def sample(self, storage, batch_size: int):
        groups = self.groups(storage)
        if not groups:
            raise RuntimeError("KeyframeBalancedSampler: cannot sample from an empty memory")
        g = len(groups)
        # Equal shares; the remainder goes to groups drawn without replacement.
        per = torch.full((g,), batch_size // g, dtype=torch.long)
        extra = torch.randperm(g, generator=self.generator)[: batch_size % g]
        per[extra] += 1
        out = []
        for members, count in zip(groups, per.tolist()):
            if count:
                pick = torch.randint(0, len(members), (count,), generator=self.generator)
                out.append(members[pick])
        index = torch.cat(out)
        return index[torch.randperm(len(index), generator=self.generator)], {}

    def extend(self, index) -> None:
        self._cached_len = -1

    def add(self, index) -> None:
        self._cached_len = -1

    def _empty(self) -> None:
        self._cached_len = -1
        self._groups = []

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state(), "group_keys": list(self.group_keys)}

    def load_state_dict(self, state_dict: dict) -> None:
        self.generator.set_state(state_dict["generator"])
        self.group_keys = tuple(state_dict["group_keys"])
        self._cached_len = -1

    def dumps(self, path) -> None:
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        state = self.state_dict()
        (path / "sampler_metadata.json").write_text(
            json.dumps({"generator": state["generator"].tolist(), "group_keys": state["group_keys"]})
        )

    def loads(self, path) -> None:
        data = json.loads((Path(path) / "sampler_metadata.json").read_text())
        self.load_state_dict(
            {"generator": torch.tensor(data["generator"], dtype=torch.uint8), "group_keys": data["group_keys"]}
        )

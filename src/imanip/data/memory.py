"""The replay memory: old skills' exemplars, a batch source like any other.

Exemplars are keyframe samples (the recorded layout) plus ``skill_id`` and
``instruction_id`` in a TorchRL ``LazyTensorStorage``; instruction strings live in the
memory's own table. Batches are drawn by the sampler given to the constructor (default: a
keyframe-balanced :class:`~imanip.data.sampling.KeyframeSampler`), so a recipe swaps it in
one line::

    ReplayMemory(sampler=torchrl.data.replay_buffers.samplers.RandomSampler())

The memory saves and loads with the run (``save(dir)`` / ``load(dir)``), its sampler's
state included when the sampler has one.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional, Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage

from ..files import DataFileError, atomic_folder, atomic_write_json, read_json
from .batches import KeyframeBatches
from .columns import in_memory
from .columns import read_columns, write_columns

STATE = "memory.json"
ROWS = "rows"


class ReplayMemory(KeyframeBatches):
    def __init__(self, capacity: int = 100_000, seed: int = 0, sampler=None):
        self.capacity = int(capacity)
        self.seed = seed
        super().__init__(LazyTensorStorage(self.capacity), [], sampler=sampler, seed=seed)
        self.skills: dict[int, str] = {}

    def _instruction_id(self, text: str) -> int:
        if text not in self.instructions:
            self.instructions.append(text)
        return self.instructions.index(text)

    def add(self, samples: TensorDictBase, instructions: Sequence[str], skill: str, skill_id: int) -> None:
        """Store exemplars of one skill."""
        n = samples.shape[0]
        if n == 0:
            return
        if len(instructions) != n:
            raise ValueError(f"ReplayMemory.add: {n} samples but {len(instructions)} instructions")
        if len(self) + n > self.capacity:
            raise ValueError(f"ReplayMemory: {len(self)} + {n} exemplars exceed the capacity {self.capacity}")
        rows = in_memory(samples).clone()
        rows.set("skill_id", torch.full((n,), skill_id, dtype=torch.long))
        rows.set("instruction_id", torch.tensor([self._instruction_id(t) for t in instructions], dtype=torch.long))
        self.skills[int(skill_id)] = skill
        self.buffer.extend(rows)

    def counts(self) -> dict[str, int]:
        if not len(self):
            return {}
        ids = self.buffer[: len(self)]["skill_id"]
        return {self.skills[int(i)]: int((ids == i).sum()) for i in ids.unique()}

    def save(self, path: str | os.PathLike) -> None:
        """Write to a unique temporary folder beside ``path``, then swap it in."""
        path = Path(path)
        with atomic_folder(path) as tmp:
            if len(self):
                # Only the filled rows: the storage is allocated at full capacity.
                write_columns(in_memory(self.buffer[: len(self)]), tmp / ROWS)
            sampler = self.sampler.state_dict() if hasattr(self.sampler, "state_dict") else {}
            atomic_write_json(tmp / STATE, dict(
                capacity=self.capacity, seed=self.seed, size=len(self), instructions=self.instructions,
                skills={str(k): v for k, v in self.skills.items()},
                sampler={k: v.tolist() if torch.is_tensor(v) else v for k, v in sampler.items()}))

    @classmethod
    def load(cls, path: str | os.PathLike, sampler=None) -> "ReplayMemory":
        """The memory saved at ``path``; a ``sampler`` given replaces the default one (its
        saved state is loaded into it when it has the same keys)."""
        path = Path(path)
        state_file = path / STATE
        if not state_file.is_file():
            raise FileNotFoundError(f"{path}: not a replay memory (no {STATE})")
        state = read_json(state_file, "replay memory state",
                          required=("capacity", "seed", "size", "instructions", "skills", "sampler"))
        mem = cls(state["capacity"], state["seed"], sampler=sampler)
        if state["size"]:
            rows_dir = path / ROWS
            if not rows_dir.is_dir():
                raise DataFileError(f"{path}: {STATE} says {state['size']} exemplars but {ROWS}/ is missing")
            mem.buffer.extend(read_columns(rows_dir, rows=int(state["size"]),
                                           required=("skill_id", "instruction_id", "keyframe_idx")).to_tensordict())
        mem.instructions = list(state["instructions"])
        mem.skills = {int(k): v for k, v in state["skills"].items()}
        saved = state["sampler"]
        if isinstance(saved, list):  # older files: the generator state alone
            saved = {"generator": saved}
        if saved and hasattr(mem.sampler, "load_state_dict"):
            own = mem.sampler.state_dict()
            if set(own) == set(saved):
                mem.sampler.load_state_dict({k: torch.tensor(v, dtype=own[k].dtype) if torch.is_tensor(own[k]) else v
                                             for k, v in saved.items()})
        return mem

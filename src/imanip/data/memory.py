"""The replay memory: old skills' exemplars in a TensorDict replay buffer.

Exemplars are keyframe samples (the recorded layout) plus ``skill_id`` and
``instruction_id``; instruction strings live in the memory's own table, because strings do
not survive tensor storage. Batches come from a :class:`KeyframeBalancedSampler`. The
memory saves and loads with the run (``save(dir)`` / ``load(dir)``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from ..files import DataFileError, atomic_folder, atomic_write_json, read_json
from .balanced_sampler import KeyframeBalancedSampler
from .columns import read_columns, write_columns

STATE = "memory.json"
ROWS = "rows"


class ReplayMemory:
    def __init__(self, capacity: int = 100_000, seed: int = 0):
        self.capacity = int(capacity)
        self.seed = seed
        self.sampler = KeyframeBalancedSampler(seed=seed)
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(self.capacity), sampler=self.sampler, batch_size=1)
        self.instructions: list[str] = []
        self.skills: dict[int, str] = {}

    def __len__(self) -> int:
        return len(self.buffer)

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
        rows = samples.exclude("index") if "index" in samples.keys() else samples
        rows = rows.to_tensordict() if hasattr(rows, "to_tensordict") else rows.clone()
        rows.set("skill_id", torch.full((n,), skill_id, dtype=torch.long))
        rows.set("instruction_id", torch.tensor([self._instruction_id(t) for t in instructions], dtype=torch.long))
        self.skills[int(skill_id)] = skill
        self.buffer.extend(rows)

    def counts(self) -> dict[str, int]:
        if not len(self):
            return {}
        ids = self.buffer[: len(self)]["skill_id"]
        return {self.skills[int(i)]: int((ids == i).sum()) for i in ids.unique()}

    def draw(self, batch_size: int) -> tuple[TensorDict, list[str]]:
        idx, _ = self.sampler.sample(self.buffer._storage, batch_size)
        rows = self.buffer._storage[idx]
        rows = rows.exclude("index") if "index" in rows.keys() else rows
        texts = [self.instructions[int(i)] for i in rows.get("instruction_id")]
        return rows.exclude("instruction_id"), texts

    def save(self, path: str | os.PathLike) -> None:
        """Write to a unique temporary folder beside ``path``, then swap it in."""
        path = Path(path)
        with atomic_folder(path) as tmp:
            if len(self):
                # Only the filled rows: the storage is allocated at full capacity.
                rows = self.buffer[: len(self)]
                rows = rows.exclude("index") if "index" in rows.keys() else rows
                write_columns(rows, tmp / ROWS)
            atomic_write_json(tmp / STATE, dict(
                capacity=self.capacity, seed=self.seed, size=len(self), instructions=self.instructions,
                skills={str(k): v for k, v in self.skills.items()},
                sampler=self.sampler.state_dict()["generator"].tolist()))

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ReplayMemory":
        path = Path(path)
        state_file = path / STATE
        if not state_file.is_file():
            raise FileNotFoundError(f"{path}: not a replay memory (no {STATE})")
        state = read_json(state_file, "replay memory state",
                          required=("capacity", "seed", "size", "instructions", "skills", "sampler"))
        mem = cls(state["capacity"], state["seed"])
        if state["size"]:
            rows_dir = path / ROWS
            if not rows_dir.is_dir():
                raise DataFileError(f"{path}: {STATE} says {state['size']} exemplars but {ROWS}/ is missing")
            mem.buffer.extend(read_columns(rows_dir, rows=int(state["size"]),
                                           required=("skill_id", "instruction_id", "keyframe_idx")).to_tensordict())
        mem.instructions = list(state["instructions"])
        mem.skills = {int(k): v for k, v in state["skills"].items()}
        mem.sampler.generator.set_state(torch.tensor(state["sampler"], dtype=torch.uint8))
        mem.sampler._cached_len = -1
        return mem


class MixedSampler:
    """Batches mixing the new skills' data and the memory at ``memory_fraction``."""

    def __init__(self, new, memory: Optional[ReplayMemory], memory_fraction: float = 0.5):
        if not 0.0 <= memory_fraction <= 1.0:
            raise ValueError(f"MixedSampler: memory_fraction must be in [0, 1], got {memory_fraction}")
        self.new = new
        self.memory = memory
        self.memory_fraction = memory_fraction

    def draw(self, batch_size: int):
        n_mem = 0
        if self.memory is not None and len(self.memory):
            n_mem = int(round(batch_size * self.memory_fraction))
            if batch_size > 1:
                n_mem = min(max(n_mem, 1), batch_size - 1)
        parts, texts = [], []
        if batch_size - n_mem:
            td, t = self.new.draw(batch_size - n_mem)
            parts.append(td)
            texts += t
        if n_mem:
            td, t = self.memory.draw(n_mem)
            keys = set(parts[0].keys(True, True)) if parts else None
            if keys is not None:
                td = td.select(*[k for k in td.keys(True, True) if k in keys])
                parts[0] = parts[0].select(*[k for k in parts[0].keys(True, True) if k in set(td.keys(True, True))])
            parts.append(td)
            texts += t
        return torch.cat(parts) if len(parts) > 1 else parts[0], texts

    def reseed(self, seed: int) -> None:
        self.new.reseed(seed)
        if self.memory is not None:
            self.memory.sampler.generator.manual_seed(int(seed) + 1)

    def state_dict(self) -> dict:
        state = {"new": self.new.state_dict()}
        if self.memory is not None:
            state["memory"] = self.memory.sampler.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.new.load_state_dict(state["new"])
        if self.memory is not None and "memory" in state:
            self.memory.sampler.load_state_dict(state["memory"])

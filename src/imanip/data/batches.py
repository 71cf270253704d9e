"""Batch sources, and from stored keyframe samples to what the policy reads.

One contract for every batch source (a stage's datasets, the replay memory, their mix): a
TorchRL replay buffer over a TensorDict storage, drawn by a TorchRL ``Sampler`` given at
construction (:class:`~imanip.data.sampling.KeyframeSampler` by default), whose
``sample(n)`` returns a TensorDict that carries its instructions under ``"instruction"``.
Strings do not survive tensor storage, so rows store an ``instruction_id`` into the
source's table, resolved when a batch is drawn.

Datasets keep RGB-D and camera matrices (a 128x128 frame is ~115 KB; a voxel grid would
be far larger), so points are back-projected per batch (:func:`to_policy_batch`). The
policy's voxel grid may differ from the one the dataset's ``trans_idx`` was computed for:
the target voxel is recomputed from the continuous keyframe position.
"""

from __future__ import annotations

from typing import Iterator, Optional, Protocol, Sequence, runtime_checkable

import torch
from tensordict import NonTensorStack, TensorDict, TensorDictBase
from torchrl.data import TensorDictReplayBuffer, TensorStorage

from ..envs.camera import depth_to_points
from ..models.voxelizer import point_to_voxel_index
from .columns import in_memory
from .sampling import KeyframeSampler


@runtime_checkable
class BatchSource(Protocol):
    """What a training stage draws its batches from (:class:`KeyframeBatches`,
    :class:`MixedBatches`, the replay memory, or a user's own).

    * ``len(source)``: the rows it can draw from (0: none, the stage refuses to start);
    * ``sample(n)``: ``n`` rows as a TensorDict with the stored sample columns and their
      texts under ``"instruction"`` (a ``NonTensorStack``);
    * ``state_dict()`` / ``load_state_dict(state)``: the random stream's position, plain
      data, saved in every training checkpoint so that a resumed stage draws what an
      uninterrupted one would;
    * ``reseed(seed)``: start another stream (each rank of a distributed run draws its own).
    """

    def __len__(self) -> int: ...

    def sample(self, batch_size: int) -> TensorDict: ...

    def state_dict(self) -> dict: ...

    def load_state_dict(self, state: dict) -> None: ...

    def reseed(self, seed: int) -> None: ...


def to_policy_batch(samples: TensorDictBase, bounds, voxel_size: int,
                    instructions: Optional[Sequence[str]] = None) -> TensorDict:
    """Samples (B,) with ``obs`` rgb/depth/intrinsics/extrinsics/low_dim, their
    ``instruction`` (or ``instructions`` given) and ``action`` when present -> a batch with
    ``("obs", "points" | "colors" | "point_mask" | "low_dim")``, ``instruction`` and
    ``action`` with ``trans_idx`` for ``voxel_size``."""
    if instructions is None:
        if "instruction" not in samples.keys():
            raise ValueError("to_policy_batch: samples carry no 'instruction' and none were given")
        instructions = instruction_list(samples)
    obs = samples.get("obs")
    for key in ("rgb", "depth", "intrinsics", "extrinsics", "low_dim"):
        if key not in obs.keys():
            raise ValueError(f"to_policy_batch: samples lack ('obs', {key!r})")
    b = samples.shape[0]
    if len(instructions) != b:
        raise ValueError(f"to_policy_batch: {b} samples but {len(instructions)} instructions")
    points, valid = depth_to_points(obs.get("depth"), obs.get("intrinsics"), obs.get("extrinsics"))
    out = TensorDict(
        {
            "obs": TensorDict(
                {
                    "points": points,
                    "colors": obs.get("rgb"),
                    "point_mask": valid,
                    "low_dim": obs.get("low_dim").to(torch.float32),
                },
                [b],
            )
        },
        [b],
    )
    out["instruction"] = NonTensorStack.from_list(list(instructions))
    if "action" in samples.keys():
        action = samples.get("action").clone()
        action.set("trans_idx", point_to_voxel_index(action.get("position"), bounds, voxel_size).long())
        out.set("action", action)
    for key in ("skill_id", "keyframe_idx", "episode", "variation"):
        if key in samples.keys():
            out.set(key, samples.get(key))
    return out


def dataset_batches(dataset, bounds, voxel_size: int, batch_size: int) -> Iterator[tuple[TensorDict, TensorDict]]:
    """A :class:`~imanip.data.dataset.KeyframeDataset` in order, ``batch_size`` rows at a time:
    ``(rows, batch)``, the rows read into memory and the batch in the policy's layout with
    their episodes' own instructions (what every offline measurement walks)."""
    if batch_size < 1:
        raise ValueError(f"dataset_batches: batch_size must be >= 1, got {batch_size}")
    for lo in range(0, len(dataset), batch_size):
        rows = in_memory(dataset.data[lo: lo + batch_size])
        yield rows, to_policy_batch(rows, bounds, voxel_size, dataset.instructions_for(rows.get("episode")))


def instruction_list(samples: TensorDictBase, key="instruction") -> list[str]:
    """The ``key`` entry (``"instruction"``) of a batch as a list of strings."""
    value = samples.get(key)
    texts = value.tolist() if hasattr(value, "tolist") else value
    return [texts] * samples.shape[0] if isinstance(texts, str) else list(texts)


class KeyframeBatches:
    """A batch source: rows in a TorchRL replay buffer, drawn by ``sampler``, each batch
    carrying its instructions.

    Args:
        storage: a TorchRL storage of rows with ``instruction_id`` (and what the sampler
            reads: ``skill_id``, ``keyframe_idx``, ``is_keyframe_obs`` for the default).
        instructions: the table ``instruction_id`` indexes.
        sampler: any TorchRL ``Sampler`` (default: a keyframe-balanced one seeded ``seed``);
            its state is part of training checkpoints (``state_dict``).
    """

    def __init__(self, storage, instructions: Sequence[str], sampler=None, seed: int = 0):
        self.sampler = sampler if sampler is not None else KeyframeSampler(seed=seed)
        self.buffer = TensorDictReplayBuffer(storage=storage, sampler=self.sampler, batch_size=None)
        self.instructions = list(instructions)

    def __len__(self) -> int:
        return len(self.buffer)

    def sample(self, batch_size: int) -> TensorDict:
        rows = in_memory(self.buffer.sample(int(batch_size)))
        texts = [self.instructions[int(i)] for i in rows.get("instruction_id").reshape(-1)]
        out = rows.exclude("instruction_id")
        out["instruction"] = NonTensorStack.from_list(texts)
        return out

    def reseed(self, seed: int) -> None:
        """Start a new random stream (each rank of a distributed run draws its own)."""
        if hasattr(self.sampler, "reseed"):
            self.sampler.reseed(seed)
        else:
            raise ValueError(f"{type(self.sampler).__name__} has no reseed(); a distributed run needs one")

    def state_dict(self) -> dict:
        return self.sampler.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.sampler.load_state_dict(state)

    @classmethod
    def from_datasets(cls, datasets: Sequence, skill_ids: Optional[Sequence[int]] = None, seed: int = 0,
                      balance: str = "keyframe", keyframe_share: Optional[float] = None, sampler=None,
                      arrival_radius: Optional[float] = None):
        """The rows of several skills' datasets in one storage (read into memory once);
        ``skill_ids`` are written into each dataset's rows (default: its position)."""
        if not datasets:
            raise ValueError("KeyframeBatches.from_datasets: needs at least one dataset")
        skill_ids = list(skill_ids) if skill_ids is not None else list(range(len(datasets)))
        if len(skill_ids) != len(datasets):
            raise ValueError(f"KeyframeBatches.from_datasets: {len(datasets)} datasets but {len(skill_ids)} skill ids")
        rows, table = dataset_rows(datasets, skill_ids)
        if sampler is None:
            sampler = KeyframeSampler(balance=balance, keyframe_share=keyframe_share, seed=seed,
                                      arrival_radius=arrival_radius)
        return cls(TensorStorage(rows), table, sampler)


def dataset_rows(datasets: Sequence, skill_ids: Sequence[int]) -> tuple[TensorDict, list[str]]:
    """The datasets' rows with ``skill_id`` and ``instruction_id`` (into the returned table)."""
    parts, table = [], []
    for ds, sid in zip(datasets, skill_ids):
        rows = in_memory(ds.data[:])
        n = rows.shape[0]
        texts = ds.instructions_for(rows.get("episode"))
        ids = []
        for t in texts:
            if t not in table:
                table.append(t)
            ids.append(table.index(t))
        rows.set("skill_id", torch.full((n,), int(sid), dtype=torch.long))
        rows.set("instruction_id", torch.tensor(ids, dtype=torch.long))
        parts.append(rows)
    return (torch.cat(parts) if len(parts) > 1 else parts[0]), table


class MixedBatches:
    """Batches mixing several sources at fixed shares (the new skills' data and the replay
    memory); every source keeps its own sampler."""

    def __init__(self, sources: Sequence, shares: Sequence[float]):
        if len(sources) != len(shares) or not sources:
            raise ValueError(f"MixedBatches: {len(sources)} sources but {len(shares)} shares")
        if any(s < 0 for s in shares) or not 0.999 < sum(shares) < 1.001:
            raise ValueError(f"MixedBatches: shares must be >= 0 and sum to 1, got {list(shares)}")
        self.sources = list(sources)
        self.shares = [float(s) for s in shares]

    def __len__(self) -> int:
        """Rows the sources with a positive share can draw from."""
        return sum(len(s) for s, p in zip(self.sources, self.shares) if p > 0)

    def counts(self, batch_size: int) -> list[int]:
        """Rows per source: the shares rounded, every source with a positive share and rows
        to give at least one (when the batch allows)."""
        live = [i for i, (s, p) in enumerate(zip(self.sources, self.shares)) if p > 0 and len(s)]
        if not live:
            raise RuntimeError(f"MixedBatches: no source with a positive share holds rows (sizes "
                               f"{[len(s) for s in self.sources]}, shares {self.shares})")
        counts = [0] * len(self.sources)
        for i in live:
            counts[i] = int(round(batch_size * self.shares[i]))
        if len(live) > 1 and batch_size >= len(live):
            for i in live:
                counts[i] = max(counts[i], 1)
        while sum(counts) > batch_size:
            counts[max(live, key=lambda i: counts[i])] -= 1
        while sum(counts) < batch_size:
            counts[live[0]] += 1
        return counts

    def sample(self, batch_size: int) -> TensorDict:
        parts = [src.sample(n) for src, n in zip(self.sources, self.counts(batch_size)) if n]
        if len(parts) == 1:
            return parts[0]
        texts = [t for p in parts for t in instruction_list(p)]
        parts = [p.exclude("instruction") for p in parts]
        # Sources may store different extras (the memory keeps skill ids of old skills only).
        keys = set(parts[0].keys(True, True))
        for p in parts[1:]:
            keys &= set(p.keys(True, True))
        out = torch.cat([p.select(*keys) for p in parts])
        out["instruction"] = NonTensorStack.from_list(texts)
        return out

    def reseed(self, seed: int) -> None:
        for i, src in enumerate(self.sources):
            src.reseed(int(seed) + i)

    def state_dict(self) -> dict:
        return {"sources": [src.state_dict() for src in self.sources]}

    def load_state_dict(self, state: dict) -> None:
        for src, s in zip(self.sources, state["sources"]):
            src.load_state_dict(s)

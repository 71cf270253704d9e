"""A skill's keyframe samples on disk: a TensorDict replay buffer on memory-mapped storage.

Layout of a dataset folder::

    meta.json    skill, env id, seeds, per-episode instructions and keyframes, camera,
                 scene bounds, voxel size of ``action/trans_idx``, library versions
    buffer/      ``TensorDictReplayBuffer.dumps`` of a ``LazyMemmapStorage``

Strings do not survive memory-mapped storage, so each sample carries its ``episode``
and the instruction lives in ``meta.json`` (``instructions[episode]``);
:meth:`KeyframeDataset.instructions_for` resolves a batch. Loading needs neither the
simulator nor a renderer.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Optional

import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

META = "meta.json"
BUFFER = "buffer"
REQUIRED_KEYS = [
    ("obs", "rgb"),
    ("obs", "depth"),
    ("obs", "intrinsics"),
    ("obs", "extrinsics"),
    ("obs", "low_dim"),
    ("action", "position"),
    ("action", "quaternion"),
    ("action", "trans_idx"),
    ("action", "rot_idx"),
    ("action", "grip"),
    ("action", "collision"),
    "episode",
    "keyframe_idx",
    "variation",
]


def _versions() -> dict:
    from ..doctor import PACKAGES, package_version

    return {name: package_version(name) for name in PACKAGES}


class KeyframeDataset:
    """Keyframe samples of one skill, with their metadata."""

    def __init__(self, data: TensorDict, meta: dict, buffer: Optional[TensorDictReplayBuffer] = None):
        missing = [k for k in REQUIRED_KEYS if k not in data.keys(include_nested=True)]
        if missing:
            raise ValueError(f"KeyframeDataset: samples lack keys {missing}")
        if "instructions" not in meta or "skill" not in meta:
            raise ValueError("KeyframeDataset: meta needs 'skill' and 'instructions'")
        self.data = data
        self.meta = meta
        self.buffer = buffer

    @property
    def skill(self) -> str:
        return self.meta["skill"]

    def __len__(self) -> int:
        return self.data.shape[0]

    def instructions_for(self, episodes: torch.Tensor) -> list[str]:
        table = self.meta["instructions"]
        return [table[int(e)] for e in episodes.reshape(-1)]

    def save(self, path: str | os.PathLike) -> Path:
        """Write atomically: a half-written dataset is never left under ``path``."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
        try:
            storage = LazyMemmapStorage(len(self), scratch_dir=str(tmp / "scratch"))
            rb = TensorDictReplayBuffer(storage=storage, batch_size=1)
            rb.extend(self.data.exclude("index") if "index" in self.data.keys() else self.data)
            rb.dumps(str(tmp / BUFFER))
            shutil.rmtree(tmp / "scratch", ignore_errors=True)
            meta = dict(self.meta)
            meta.setdefault("versions", _versions())
            meta["samples"] = len(self)
            (tmp / META).write_text(json.dumps(meta, indent=1))
            if path.exists():
                shutil.rmtree(path)
            os.replace(tmp, path)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "KeyframeDataset":
        path = Path(path)
        meta_file = path / META
        if not meta_file.is_file():
            raise FileNotFoundError(f"{path}: not a keyframe dataset (no {META})")
        try:
            meta = json.loads(meta_file.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{meta_file}: invalid JSON ({exc})") from exc
        if "samples" not in meta:
            raise ValueError(f"{meta_file}: missing key 'samples'")
        storage = LazyMemmapStorage(int(meta["samples"]))
        rb = TensorDictReplayBuffer(storage=storage, batch_size=1)
        rb.loads(str(path / BUFFER))
        data = rb[:]
        if data.shape[0] != meta["samples"]:
            raise ValueError(f"{path}: meta.json says {meta['samples']} samples, the buffer holds {data.shape[0]}")
        return cls(data, meta, rb)

    def take(self, rows: torch.Tensor, **meta) -> "KeyframeDataset":
        """These rows (indices or a bool mask) as an in-memory dataset; ``meta`` updates its metadata."""
        rows = torch.as_tensor(rows)
        if rows.dtype == torch.bool:
            rows = torch.nonzero(rows.reshape(-1)).squeeze(-1)
        data = self.data[rows]
        data = data.to_tensordict() if hasattr(data, "to_tensordict") else data
        data = data.exclude("index") if "index" in data.keys() else data
        return KeyframeDataset(data, dict(self.meta, samples=int(rows.numel()), **meta))

    def first_episodes(self, count: int) -> "KeyframeDataset":
        """The samples of episodes ``0 .. count - 1`` only (in memory)."""
        if count < 1:
            raise ValueError(f"first_episodes: count must be >= 1, got {count}")
        have = self.episodes()
        if count > have:
            raise ValueError(f"{self.skill}: asked for {count} episodes, the dataset holds {have}")
        return self.take(self.data.get("episode").reshape(-1) < count, episodes=count)

    def episodes(self) -> int:
        return int(self.meta.get("episodes", int(self.data["episode"].max()) + 1))

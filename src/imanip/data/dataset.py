"""A skill's keyframe samples on disk: memory-mapped columns and a JSON description.

Layout of a dataset folder::

    meta.json    skill, env id, seeds, per-episode instructions and keyframes, camera,
                 scene bounds, voxel size of ``action/trans_idx``, sample count, versions
    columns/     one ``.npy`` per key (:mod:`imanip.data.columns`), memory-mapped on load

Nothing on the load path unpickles: TorchRL's ``ReplayBuffer.loads`` did (its
``prefetch.pkl`` and memmap metadata), so datasets written in that layout (a ``buffer/``
folder) are refused with a message to re-record them.

Strings do not survive memory-mapped storage, so each sample carries its ``episode``
and the instruction lives in ``meta.json`` (``instructions[episode]``);
:meth:`KeyframeDataset.instructions_for` resolves a batch. Loading needs neither the
simulator nor a renderer.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from tensordict import TensorDict

from ..files import DataFileError, atomic_folder, atomic_write_json, claim_output, read_json
from .columns import in_memory, read_columns, write_columns
from .recovery import RECOVERY_KEY
from ..doctor import PACKAGES, package_version

META = "meta.json"
COLUMNS = "columns"
#: the layout before columns/ (TorchRL's replay-buffer dump), refused on load
LEGACY_BUFFER = "buffer"
#: what a dataset folder holds; ``save(overwrite=True)`` replaces only these
ENTRIES = (META, COLUMNS, LEGACY_BUFFER)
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
    return {name: package_version(name) for name in PACKAGES}


class KeyframeDataset:
    """Keyframe samples of one skill, with their metadata."""

    def __init__(self, data: TensorDict, meta: dict):
        missing = [k for k in REQUIRED_KEYS if k not in data.keys(include_nested=True)]
        if missing:
            raise ValueError(f"KeyframeDataset: samples lack keys {missing}")
        if "instructions" not in meta or "skill" not in meta:
            raise ValueError("KeyframeDataset: meta needs 'skill' and 'instructions'")
        if RECOVERY_KEY not in data.keys():
            # Recorded before recovery samples existed: every row is a demo's own. A shallow
            # copy gets the column, so the caller's TensorDict is left as it was given.
            data = data.clone(recurse=False)
            data.set(RECOVERY_KEY, torch.zeros(data.shape[0], dtype=torch.bool))
        self.data = data
        self.meta = meta

    @property
    def skill(self) -> str:
        return self.meta["skill"]

    def __len__(self) -> int:
        return self.data.shape[0]

    def instructions_for(self, episodes: torch.Tensor) -> list[str]:
        table = self.meta["instructions"]
        return [table[int(e)] for e in episodes.reshape(-1)]

    def save(self, path: str | os.PathLike, overwrite: bool = False) -> Path:
        """Write atomically: a half-written dataset is never left under ``path``.

        An existing dataset at ``path`` is replaced only with ``overwrite``; a folder holding
        anything else is never touched.
        """
        path = self.check_target(path, overwrite)
        with atomic_folder(path) as tmp:
            data = self.data.exclude("index") if "index" in self.data.keys() else self.data
            write_columns(data, tmp / COLUMNS)
            meta = dict(self.meta)
            meta.setdefault("versions", _versions())
            meta["samples"] = len(self)
            atomic_write_json(tmp / META, meta)
        return path

    @staticmethod
    def check_target(path: str | os.PathLike, overwrite: bool = False) -> Path:
        """``path`` if a dataset may be written there: new, empty, or (with ``overwrite``)
        holding a dataset and nothing else."""
        # Replaced later by the atomic swap, so nothing is deleted here (resumable=overwrite).
        return claim_output(path, ENTRIES, command="imanip record", resumable=overwrite, resume_flag=None)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "KeyframeDataset":
        path = Path(path)
        meta_file = path / META
        if not meta_file.is_file():
            raise FileNotFoundError(f"{path}: not a keyframe dataset (no {META})")
        meta = read_json(meta_file, "dataset description", required=("skill", "instructions", "samples", "bounds"))
        bounds = meta["bounds"]
        if not (isinstance(bounds, list) and len(bounds) == 6 and all(isinstance(b, (int, float)) for b in bounds)):
            raise DataFileError(f"{meta_file}: 'bounds' must be 6 numbers (x0 y0 z0 x1 y1 z1), got {bounds!r}")
        if not isinstance(meta["samples"], int) or meta["samples"] < 0:
            raise DataFileError(f"{meta_file}: 'samples' must be a count, got {meta['samples']!r}")
        if not (path / COLUMNS).is_dir():
            if (path / LEGACY_BUFFER).is_dir():
                raise DataFileError(
                    f"{path}: recorded by an older imanip as a TorchRL buffer dump, whose loader unpickles "
                    f"(it can run code); re-record it with 'imanip record'"
                )
            raise DataFileError(f"{path}: no {COLUMNS}/ folder beside {META}")
        data = read_columns(path / COLUMNS, rows=int(meta["samples"]), required=REQUIRED_KEYS)
        if len(meta["instructions"]) == 0:
            raise DataFileError(f"{meta_file}: 'instructions' is empty")
        episodes = data.get("episode")
        if len(data) and int(episodes.max()) >= len(meta["instructions"]):
            raise DataFileError(f"{meta_file}: samples reach episode {int(episodes.max())}, "
                                f"'instructions' lists {len(meta['instructions'])}")
        return cls(data, meta)

    def take(self, rows: torch.Tensor, **meta) -> "KeyframeDataset":
        """These rows (indices or a bool mask) as an in-memory dataset; ``meta`` updates its metadata."""
        rows = torch.as_tensor(rows)
        if rows.dtype == torch.bool:
            rows = torch.nonzero(rows.reshape(-1)).squeeze(-1)
        data = in_memory(self.data[rows])
        return KeyframeDataset(data, dict(self.meta, samples=int(rows.numel()), **meta))

    def first_episodes(self, count: int) -> "KeyframeDataset":
        """The samples of episodes ``0 .. count - 1`` only (in memory)."""
        if count < 1:
            raise ValueError(f"first_episodes: count must be >= 1, got {count}")
        have = self.episodes()
        if count > have:
            raise ValueError(f"{self.skill}: asked for {count} episodes, the dataset holds {have}")
        return self.take(self.data.get("episode").reshape(-1) < count, episodes=count)

    def without_recovery(self) -> "KeyframeDataset":
        """The demos' own samples only (:mod:`imanip.data.recovery`), in memory."""
        keep = ~self.data.get(RECOVERY_KEY).reshape(-1).bool()
        return self if bool(keep.all()) else self.take(keep, recovery=None)

    def episodes(self) -> int:
        return int(self.meta.get("episodes", int(self.data["episode"].max()) + 1))

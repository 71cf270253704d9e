"""From stored keyframe samples to what the policy reads.

Datasets keep RGB-D and camera matrices (a 128x128 frame is ~115 KB; a voxel grid would
be far larger), so points are back-projected per batch. The policy's voxel grid may
differ from the one the dataset's ``trans_idx`` was computed for: the target voxel is
recomputed from the continuous keyframe position.
"""

from __future__ import annotations

from typing import Optional, Sequence

import torch
from tensordict import NonTensorStack, TensorDict, TensorDictBase

from ..envs.camera import depth_to_points
from ..models.voxelizer import point_to_voxel_index


def to_policy_batch(samples: TensorDictBase, instructions: Sequence[str], bounds, voxel_size: int) -> TensorDict:
    """Samples (B,) with ``obs`` rgb/depth/intrinsics/extrinsics/low_dim (and ``action``)
    -> a batch with ``("obs", "points" | "colors" | "point_mask" | "low_dim")``,
    ``instruction`` and, when present, ``action`` with ``trans_idx`` for ``voxel_size``."""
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


BALANCES = ("keyframe", "uniform")


class DatasetSampler:
    """Batches over several skills' datasets, reproducible and resumable.

    Args:
        datasets: :class:`~imanip.data.dataset.KeyframeDataset` s (one per skill).
        seed: seeds the sampler's own generator; its state is part of checkpoints.
        skill_ids: the ``skill_id`` written into each dataset's samples (default: its
            position in ``datasets``); a scenario passes the skills' global indices.
        balance: ``"keyframe"`` (default): every skill equally often, and within a skill
            every keyframe index equally often; ``"uniform"``: every stored sample equally.
            Demo augmentation stores many frames on the way to a keyframe and one before
            a gripper toggle, so uniform batches under-train exactly the keyframes where
            the arm stands still: a policy that never learned "now open the gripper"
            repeats its last keyframe until the episode runs out.
        keyframe_share: with ``balance="keyframe"``, the share of each keyframe group's
            weight given to its keyframe observations (``is_keyframe_obs``: the frame where
            the previous keyframe was reached, the state a closed-loop rollout stands in);
            ``None`` (default) weighs every frame of a group equally. Demo augmentation
            stores 3-6 frames per keyframe, so uniform groups train the states a rollout
            visits only a fifth to a third of the time.
    """

    def __init__(self, datasets: Sequence, seed: int = 0, skill_ids: Optional[Sequence[int]] = None,
                 balance: str = "keyframe", keyframe_share: Optional[float] = None):
        if not datasets:
            raise ValueError("DatasetSampler: needs at least one dataset")
        self.datasets = list(datasets)
        self.skill_ids = list(skill_ids) if skill_ids is not None else list(range(len(self.datasets)))
        if len(self.skill_ids) != len(self.datasets):
            raise ValueError(f"DatasetSampler: {len(self.datasets)} datasets but {len(self.skill_ids)} skill ids")
        self.sizes = torch.tensor([len(d) for d in self.datasets])
        self.offsets = torch.cumsum(self.sizes, 0) - self.sizes
        self.total = int(self.sizes.sum())
        if balance not in BALANCES:
            raise ValueError(f"DatasetSampler: balance must be one of {BALANCES}, got {balance!r}")
        self.balance = balance
        if keyframe_share is not None:
            if balance != "keyframe":
                raise ValueError("DatasetSampler: keyframe_share needs balance='keyframe'")
            if not 0.0 < float(keyframe_share) < 1.0:
                raise ValueError(f"DatasetSampler: keyframe_share must lie in (0, 1), got {keyframe_share!r}")
        self.keyframe_share = None if keyframe_share is None else float(keyframe_share)
        self.weights = self._keyframe_weights() if balance == "keyframe" else None
        self.generator = torch.Generator().manual_seed(seed)

    def _keyframe_weights(self) -> torch.Tensor:
        parts = []
        for ds in self.datasets:
            if "keyframe_idx" not in ds.data.keys():
                raise KeyError(f"DatasetSampler: {ds.skill} samples lack 'keyframe_idx' (needed by balance='keyframe')")
            kf = ds.data.get("keyframe_idx").reshape(-1).long()
            _, inverse, counts = torch.unique(kf, return_inverse=True, return_counts=True)
            if self.keyframe_share is None:
                parts.append(1.0 / (counts[inverse].double() * len(counts)))
            else:
                parts.append(self._share_keyframe_obs(ds, inverse, len(counts)))
        return torch.cat(parts) / len(self.datasets)

    def _share_keyframe_obs(self, ds, group: torch.Tensor, n_groups: int) -> torch.Tensor:
        """Per-sample weights summing to 1/n_groups per group, ``keyframe_share`` of it on
        the group's keyframe observations (a group with only one kind keeps it all)."""
        if "is_keyframe_obs" not in ds.data.keys():
            raise KeyError(f"DatasetSampler: {ds.skill} samples lack 'is_keyframe_obs' (needed by keyframe_share)")
        at_key = ds.data.get("is_keyframe_obs").reshape(-1).bool()
        n_key = torch.zeros(n_groups, dtype=torch.float64).index_add_(0, group, at_key.double())
        n_other = torch.bincount(group, minlength=n_groups).double() - n_key
        share = torch.full((n_groups,), self.keyframe_share, dtype=torch.float64)
        share = torch.where(n_other == 0, torch.ones_like(share), torch.where(n_key == 0, torch.zeros_like(share), share))
        w_key = share / n_key.clamp(min=1)
        w_other = (1 - share) / n_other.clamp(min=1)
        return torch.where(at_key, w_key[group], w_other[group]) / n_groups

    def draw(self, batch_size: int) -> tuple[TensorDict, list[str]]:
        if self.weights is None:
            flat = torch.randint(0, self.total, (batch_size,), generator=self.generator)
        else:
            flat = torch.multinomial(self.weights, batch_size, replacement=True, generator=self.generator)
        return self.gather(flat)

    def gather(self, flat: torch.Tensor) -> tuple[TensorDict, list[str]]:
        which = torch.searchsorted(self.offsets, flat, right=True) - 1
        parts, texts, order = [], [], []
        # One indexed read per dataset (memory-mapped storage is slow per row).
        for ds_idx in which.unique().tolist():
            pos = torch.nonzero(which == ds_idx).squeeze(-1)
            ds = self.datasets[ds_idx]
            rows = ds.data[flat[pos] - self.offsets[ds_idx]]
            rows = rows.exclude("index") if "index" in rows.keys() else rows
            rows = rows.to_tensordict() if hasattr(rows, "to_tensordict") else rows
            rows.set("skill_id", torch.full((len(pos),), self.skill_ids[ds_idx], dtype=torch.long))
            parts.append(rows)
            texts += ds.instructions_for(rows.get("episode"))
            order.append(pos)
        batch = torch.cat(parts) if len(parts) > 1 else parts[0]
        inverse = torch.empty(len(flat), dtype=torch.long)
        inverse[torch.cat(order)] = torch.arange(len(flat))
        return batch[inverse], [texts[i] for i in inverse.tolist()]

    def reseed(self, seed: int) -> None:
        """Start a new random stream (each rank of a distributed run draws its own)."""
        self.generator.manual_seed(int(seed))

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])

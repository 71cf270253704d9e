"""Does the policy read its instruction? A counterfactual test on recorded samples.

Every skill of the suite has variations that only the instruction tells apart (which tap,
drawer, jar, item or dustpan), so a policy that ignores the instruction can at best guess
the variation. The offline match cannot show this: on a training scene the policy may
have learned the answer by heart. Here each sample is run twice, with its own
instruction and with another of the same skill's instructions: ``moved`` is the fraction
of samples whose predicted voxel changes by more than two voxels (Chebyshev). A policy
that reads the instruction moves on every sample whose target depends on it (the first
keyframe of a choice among objects); one that ignores it scores 0.

``first_keyframe`` is the translation match (within one voxel) on the episodes' first
keyframe observations, where the robot has not yet touched anything and only the
instruction can say which object comes first.
"""

from __future__ import annotations

import torch

from ..data.batches import dataset_batches, instruction_list, to_policy_batch
from ..models.actions import decode_action


def swapped_instructions(instructions: list[str], table: list[str]) -> list[str]:
    """For each instruction, the next distinct one of ``table`` (sorted, cyclic)."""
    names = sorted(set(table))
    if len(names) < 2:
        raise ValueError(f"swapped_instructions: needs at least two distinct instructions, got {names}")
    return [names[(names.index(t) + 1) % len(names)] for t in instructions]


@torch.no_grad()
def instruction_sensitivity(module, dataset, batch: int = 16) -> dict:
    """``moved``, ``first_keyframe`` and their counts for one skill's dataset; ``moved`` is
    None when the dataset holds a single instruction (nothing to swap)."""
    cfg = module.policy.config
    table = list(dataset.meta["instructions"])
    can_swap = len(set(table)) > 1
    was_training = module.training
    module.eval()
    moved = n = first = first_hits = 0
    for rows, td in dataset_batches(dataset, cfg.scene_bounds, cfg.voxel_size, batch):
        own = instruction_list(td)
        module(td)
        pred = decode_action(td, cfg.scene_bounds, cfg.rotation_resolution)["trans_idx"]
        target = td.get(("action", "trans_idx"))
        is_first = rows.get("keyframe_idx").reshape(-1) == 0
        if "is_keyframe_obs" in rows.keys():
            is_first = is_first & rows.get("is_keyframe_obs").reshape(-1).bool()
        hit = (pred - target).abs().max(dim=-1).values <= 1
        first += int(is_first.sum())
        first_hits += int((hit & is_first).sum())
        if can_swap:
            other = to_policy_batch(rows, cfg.scene_bounds, cfg.voxel_size, swapped_instructions(own, table))
            module(other)
            alt = decode_action(other, cfg.scene_bounds, cfg.rotation_resolution)["trans_idx"]
            moved += int(((alt - pred).abs().max(dim=-1).values > 2).sum())
        n += len(rows)
    module.train(was_training)
    return dict(
        moved=round(moved / max(n, 1), 4) if can_swap else None,
        samples=n,
        first_keyframe=round(first_hits / first, 4) if first else None,
        first_keyframes=first,
    )

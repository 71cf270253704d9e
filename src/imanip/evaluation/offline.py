"""Offline evaluation: how often the policy's greedy action matches the demonstration's.

No simulator: a sample counts as solved when the predicted voxel is within one voxel of
the target (Chebyshev distance), all three rotation bins are within one bin, and gripper
and collision flags are right. Useful for fast tests and as a cheap proxy between stages;
success in the simulator remains the measure reported.
"""

from __future__ import annotations

from typing import Mapping

import torch


@torch.no_grad()
def action_match_rate(module, dataset, batch: int = 8) -> float:
    from ..models.actions import decode_action
    from ..training.batches import to_policy_batch

    cfg = module.policy.config
    module.eval()
    hits, n = 0, len(dataset)
    for lo in range(0, n, batch):
        rows = dataset.data[lo : lo + batch]
        td = to_policy_batch(rows, dataset.instructions_for(rows.get("episode")), cfg.scene_bounds, cfg.voxel_size)
        module(td)
        pred = decode_action(td, cfg.scene_bounds, cfg.rotation_resolution)
        target = td.get("action")
        bins = cfg.rotation_bins
        d_rot = (pred["rot_idx"] - target["rot_idx"]).abs()
        d_rot = torch.minimum(d_rot, bins - d_rot)
        ok = (
            ((pred["trans_idx"] - target["trans_idx"]).abs().max(dim=-1).values <= 1)
            & (d_rot.max(dim=-1).values <= 1)
            & (pred["gripper_open"].long() == target["grip"].reshape(-1))
            & (pred["ignore_collision"].long() == target["collision"].reshape(-1))
        )
        hits += int(ok.sum())
    return hits / max(n, 1)


def offline_evaluator(datasets: Mapping):
    """An evaluator for :class:`~imanip.continual.ContinualLearner` that needs no simulator."""

    def evaluate(module, skills):
        return {s: action_match_rate(module, datasets[s]) for s in skills}

    return evaluate

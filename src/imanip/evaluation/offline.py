"""Offline evaluation: how often the policy's greedy action matches the demonstration's.

No simulator: a sample counts as solved when the predicted voxel is within one voxel of
the target (Chebyshev distance), all three rotation bins are within one bin, and gripper
and collision flags are right. Useful for fast tests and as a cheap proxy between stages;
success in the simulator remains the measure reported.
"""

from __future__ import annotations

from typing import Mapping

import torch

from ..data.batches import dataset_batches
from ..models.actions import decode_action
from ..observation import TCP_SLICE


HEADS = ("trans", "rot", "grip", "collision", "all")


def subsample(ds, limit: int, seed: int):
    """At most ``limit`` samples of ``ds``, a fixed random choice kept in order (0: all)."""
    if not limit or len(ds) <= limit:
        return ds
    return ds.take(torch.randperm(len(ds), generator=torch.Generator().manual_seed(seed))[:limit].sort().values)


def keyframe_observations(ds, limit: int = 0, seed: int = 0):
    """The dataset's keyframe observations (at most ``limit``, a fixed random choice): the
    samples whose action a closed-loop episode asks for first. None for datasets recorded
    before they were marked."""
    if "is_keyframe_obs" not in ds.data.keys():
        return None
    return subsample(ds.take(ds.data["is_keyframe_obs"].reshape(-1).bool()), limit, seed)


@torch.no_grad()
def action_match(module, dataset, batch: int = 8) -> dict:
    """Per head, the fraction of the dataset's samples the greedy action gets right:
    ``trans`` (within one voxel), ``rot`` (every axis within one bin), ``grip``,
    ``collision``, ``all`` (all four), plus ``position_error_m`` (mean distance of the
    decoded position to the keyframe's), ``samples`` and ``stays``: of the ``away`` samples
    (whose target lies more than two voxels from the tool), the fraction where the policy
    sends the tool to within one voxel of where it stands (in closed loop: "stuck")."""

    cfg = module.policy.config
    was_training = module.training
    module.eval()
    hits = {h: 0 for h in HEADS}
    err, n = 0.0, len(dataset)
    voxel = (cfg.scene_bounds[3] - cfg.scene_bounds[0]) / cfg.voxel_size
    away = stays = 0
    for rows, td in dataset_batches(dataset, cfg.scene_bounds, cfg.voxel_size, batch):
        module(td)
        pred = decode_action(td, cfg.scene_bounds, cfg.rotation_resolution)
        target = td.get("action")
        bins = cfg.rotation_bins
        d_rot = (pred["rot_idx"] - target["rot_idx"]).abs()
        d_rot = torch.minimum(d_rot, bins - d_rot)
        ok = dict(
            trans=(pred["trans_idx"] - target["trans_idx"]).abs().max(dim=-1).values <= 1,
            rot=d_rot.max(dim=-1).values <= 1,
            grip=pred["gripper_open"].long() == target["grip"].reshape(-1),
            collision=pred["ignore_collision"].long() == target["collision"].reshape(-1),
        )
        ok["all"] = ok["trans"] & ok["rot"] & ok["grip"] & ok["collision"]
        for h in HEADS:
            hits[h] += int(ok[h].sum())
        err += float((pred["position"] - target["position"].float()).norm(dim=-1).sum())
        tool = rows.get(("obs", "low_dim"))[:, TCP_SLICE[0]:TCP_SLICE[1]].float()
        far = (target["position"].float() - tool).norm(dim=-1) > 2 * voxel
        away += int(far.sum())
        stays += int((far & ((pred["position"] - tool).norm(dim=-1) < voxel)).sum())
    module.train(was_training)
    out = {h: hits[h] / max(n, 1) for h in HEADS}
    out["position_error_m"] = err / max(n, 1)
    out["samples"] = n
    out["stays"] = stays / away if away else 0.0
    out["away"] = away
    return out


def action_match_rate(module, dataset, batch: int = 8) -> float:
    """The fraction of samples whose greedy action matches on every head."""
    return action_match(module, dataset, batch)["all"]


def offline_evaluator(datasets: Mapping):
    """An evaluator for :class:`~imanip.continual.ContinualLearner` that needs no simulator."""

    def evaluate(module, skills, stage=None, out=None, logger=None):
        return {s: action_match_rate(module, datasets[s]) for s in skills}

    return evaluate

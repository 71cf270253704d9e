"""Ranked alternative keyframes for one observation (fallback decoding).

A keyframe policy is scored on its greedy keyframe: the translation heatmap's argmax,
with the rotation and flags the heads predict there (PerAct's decoding). Some greedy
keyframes are dead ends that a rollout can see before the arm moves: the arm cannot
reach the pose; the pose is the one the robot has just reached, so the scene would not
change and the episode would end stuck; or it closes a cycle of two or three keyframes
that the stop rules end as looping (:func:`imanip.evaluation.rollout.dead_end`).
:func:`candidate_actions` ranks the alternatives the same forward pass already scores, so
that a rollout (``evaluate_skills(..., candidates=k)``) can take the best one that is not a
dead end instead of ending there.

Alternatives are the next-highest voxels of the heatmap after non-maximum suppression:
every voxel within ``separation`` voxels (Chebyshev) of a higher-ranked one is skipped,
so the second choice is another place, not the first one's neighbour. With
``local_features`` the rotation, gripper and collision heads are read again at each
alternative's voxel, as they would be had it been the argmax.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torch import Tensor

from ..data.batches import to_policy_batch
from ..models.actions import as_env_action, decode_action
from ..models.policy import HEAD_TARGET_KEY

_OBS_KEYS = ("rgb", "depth", "intrinsics", "extrinsics", "low_dim")


def observation_batch(module, obs: TensorDict, copies: int = 1) -> TensorDict:
    """One environment observation (no batch dim) -> the policy's input batch of ``copies``."""
    cfg = module.policy.config
    sample = TensorDict({"obs": TensorDict({k: obs.get(k) for k in _OBS_KEYS}, [])}, [])
    samples = sample.unsqueeze(0).expand(copies).clone()
    return to_policy_batch(samples, cfg.scene_bounds, cfg.voxel_size, [obs.get("instruction")] * copies)


def ranked_voxels(trans: Tensor, k: int, separation: int = 1) -> Tensor:
    """(V, V, V) heatmap -> (n, 3) long voxel indices, best first, n <= ``k``; each lies
    more than ``separation`` voxels (Chebyshev) from every better one."""
    if trans.dim() != 3 or not (trans.shape[0] == trans.shape[1] == trans.shape[2]):
        raise ValueError(f"ranked_voxels: the heatmap must be (V, V, V), got {tuple(trans.shape)}")
    if k < 1 or separation < 0:
        raise ValueError(f"ranked_voxels: need k >= 1 and separation >= 0, got k={k}, separation={separation}")
    v, s = trans.shape[0], int(separation)
    scores = trans.detach().float().clone()
    picked = []
    for _ in range(k):
        flat = int(scores.argmax())
        if scores.reshape(-1)[flat] == float("-inf"):
            break  # the whole grid is suppressed
        i, j, l = flat // (v * v), (flat // v) % v, flat % v
        picked.append((i, j, l))
        scores[max(0, i - s): i + s + 1, max(0, j - s): j + s + 1, max(0, l - s): l + s + 1] = float("-inf")
    return torch.tensor(picked, dtype=torch.long).reshape(-1, 3)


@torch.no_grad()
def candidate_actions(module, obs: TensorDict, k: int, separation: int = 1) -> Tensor:
    """Up to ``k`` (9,) keyframe actions for one observation, best first; the first is the
    greedy keyframe :func:`~imanip.evaluation.rollout.policy_action` returns."""
    cfg = module.policy.config
    out = module(observation_batch(module, obs))
    voxels = ranked_voxels(out.get(("q", "trans"))[0], k, separation)
    n = voxels.shape[0]
    if cfg.local_features and n > 1:
        batch = observation_batch(module, obs, copies=n)
        batch.set(HEAD_TARGET_KEY, voxels)
        out = module(batch)
    else:
        out = out.select("q").expand(n)
    actions = as_env_action(decode_action(out, cfg.scene_bounds, cfg.rotation_resolution, trans_idx=voxels))
    if not bool(torch.isfinite(actions).all()):
        raise ValueError("candidate_actions: the policy predicted non-finite keyframes: its weights are corrupted "
                         "or training diverged")
    return actions

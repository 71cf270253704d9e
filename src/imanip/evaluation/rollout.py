"""Roll a keyframe policy out: observation -> predicted keyframe -> motion executor.

Episodes use fixed seeds from :data:`EVAL_SEED_BASE` on (demonstrations are recorded
from seed 0 up, so evaluation scenes are never training scenes) and cycle through the
skill's variations, so ``episodes`` covers them evenly. An episode ends on success,
after ``max_keyframes`` actions, or when a predicted keyframe is unreachable.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Optional, Sequence

import torch
from tensordict import TensorDict

EVAL_SEED_BASE = 100_000


@torch.no_grad()
def policy_action(module, obs: TensorDict) -> torch.Tensor:
    """One environment observation (no batch dim) -> a (9,) keyframe action."""
    from ..models.actions import as_env_action, decode_action
    from ..training.batches import to_policy_batch

    cfg = module.policy.config
    sample = TensorDict(
        {"obs": TensorDict({k: obs.get(k) for k in ("rgb", "depth", "intrinsics", "extrinsics", "low_dim")}, [])},
        [],
    ).unsqueeze(0)
    batch = to_policy_batch(sample, [obs.get("instruction")], cfg.scene_bounds, cfg.voxel_size)
    out = module(batch)
    return as_env_action(decode_action(out, cfg.scene_bounds, cfg.rotation_resolution))[0]


def evaluate_skills(
    module,
    skills: Sequence[str],
    episodes: int = 25,
    max_keyframes: int = 25,
    seed_base: int = EVAL_SEED_BASE,
    video_dir: Optional[str] = None,
    progress: Optional[Callable[[str, int, int], None]] = None,
) -> dict:
    """Success per skill: ``{skill: {"success": rate, "successes": k, "episodes": n, ...}}``."""
    import imanip_envs

    from ..envs.maniskill_env import ManiSkillEnv

    if episodes <= 0:
        raise ValueError(f"evaluate: episodes must be positive, got {episodes}")
    module.eval()
    results = {}
    for skill in skills:
        cls = imanip_envs.SKILLS.get(skill)
        if cls is None:
            raise KeyError(f"unknown skill {skill!r}; known skills: {', '.join(sorted(imanip_envs.SKILLS))}")
        env = ManiSkillEnv(imanip_envs.env_id(skill), obs_mode="rgbd", action_mode="keyframe", max_keyframes=max_keyframes)
        count = cls.num_variations()
        successes, keyframes, statuses = 0, [], {}
        t0 = time.perf_counter()
        for i in range(episodes):
            td = env.reset(
                TensorDict({"seed": torch.tensor(seed_base + i), "variation": torch.tensor(i % count)}, [])
            )
            frames = [td["rgb"]]
            n = 0
            while not td["done"].item():
                action = policy_action(module, td)
                td = env.step(td.set("action", action))["next"]
                frames.append(td["rgb"])
                n += 1
            ok = bool(td["success"].item())
            successes += int(ok)
            keyframes.append(n)
            if not ok:
                reason = "unreachable" if not td["reached"].item() else "not solved"
                statuses[reason] = statuses.get(reason, 0) + 1
            if video_dir:
                _save_video(frames, Path(video_dir) / f"{skill}_ep{i:03d}_{'ok' if ok else 'fail'}.mp4")
            if progress is not None:
                progress(skill, i + 1, successes)
        env.close()
        results[skill] = dict(
            success=successes / episodes,
            successes=successes,
            episodes=episodes,
            keyframes_mean=sum(keyframes) / len(keyframes),
            failures=statuses,
            seconds=round(time.perf_counter() - t0, 2),
        )
    return results


def _save_video(frames, path: Path) -> None:
    import imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    images = [f.permute(1, 2, 0).numpy() for f in frames]
    imageio.mimsave(str(path), images, fps=2)

"""Scripted-expert success per skill: rate over N seeds, mean keyframes, seconds per demo.

    python benchmarks/expert_success.py [--skills a,b] [--seeds 50] [--json]

No rendering (state observations only): this measures the experts, not the camera.
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from tensordict import TensorDict


def measure(skill: str, seeds: int, start: int = 0) -> dict:
    import imanip_envs
    from imanip.envs import ManiSkillEnv

    env = ManiSkillEnv(imanip_envs.env_id(skill), obs_mode="state", action_mode="keyframe")
    ok, keyframes, failures = 0, 0, {}
    t = time.perf_counter()
    per_variation = {}
    for seed in range(start, start + seeds):
        td = env.reset(TensorDict({"seed": torch.tensor(seed)}, []))
        n = 0
        for wp in env.base.expert():
            td = env.step(td.set("action", torch.from_numpy(wp.as_action())))["next"]
            n += 1
            if td["done"].item():
                break
        success = bool(td["success"].item())
        v = int(td["variation"].item())
        per_variation.setdefault(v, [0, 0])
        per_variation[v][0] += int(success)
        per_variation[v][1] += 1
        ok += int(success)
        keyframes += n
        if not success:
            failures[seed] = v
    seconds = time.perf_counter() - t
    env.close()
    return dict(
        skill=skill,
        seeds=seeds,
        success=ok / seeds,
        mean_keyframes=keyframes / seeds,
        seconds_per_demo=seconds / seeds,
        failed_seeds=failures,
        variations_seen=len(per_variation),
    )


def main():
    import imanip_envs

    parser = argparse.ArgumentParser()
    parser.add_argument("--skills", default=",".join(sorted(imanip_envs.SKILLS)))
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--start", type=int, default=0)
    args = parser.parse_args()
    for skill in args.skills.split(","):
        print(json.dumps(measure(skill.strip(), args.seeds, args.start)), flush=True)


if __name__ == "__main__":
    main()

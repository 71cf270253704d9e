"""Where a closed-loop evaluation episode's seconds go: the evaluation's own episodes under
cProfile, their time split by stage (policy forward, camera render, physics control steps,
the task's success checks, inverse kinematics, path planning, resets). One JSON line.

    python benchmarks/eval_profile.py runs/base5/policy.pt --skills open_drawer,close_jar --episodes 3

One process, ``--threads`` torch threads (an evaluation worker uses one). A first episode,
not profiled, pays the process's one-off costs (the renderer's first picture, ~12 s on
lavapipe); the stages overlap (a control step includes the task's hooks), so their shares
do not sum to 1. cProfile slows Python-heavy stages more than native ones: compare shares
of one run, or a change against the same run's baseline.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import time

# stage -> (function name, file suffix) whose cumulative time it is
STAGES = {
    "episode": ("_episode_row", "imanip/evaluation/rollout.py"),
    "policy_forward": ("policy_action", "imanip/evaluation/rollout.py"),
    "render": ("render_camera", "imanip/envs/maniskill_env.py"),
    "move": ("move_to", "imanip/envs/executor.py"),
    "control_steps": ("step", "imanip/envs/executor.py"),
    "physics": ("step", "mani_skill/envs/scene.py"),
    "task_evaluate": ("evaluate", ""),
    "inverse_kinematics": ("inverse_kinematics", "imanip/envs/executor.py"),
    "planning": ("plan", "imanip/envs/executor.py"),
    "reset": ("_reset", "imanip/envs/maniskill_env.py"),
}


def stage_seconds(stats: pstats.Stats) -> dict:
    out = {}
    for stage, (func, suffix) in STAGES.items():
        total = 0.0
        for (path, _, name), (_, _, _, cumulative, _) in stats.stats.items():
            if name != func:
                continue
            if stage == "task_evaluate":
                # every skill's evaluate(), wherever the skill is defined, but not the wrapper
                if "mani_skill/" in path or path.endswith("executor.py"):
                    continue
            elif not path.endswith(suffix):
                continue
            total += cumulative
        out[stage] = round(total, 2)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--skills", required=True, help="comma-separated")
    p.add_argument("--episodes", type=int, default=3, help="profiled episodes per skill")
    p.add_argument("--max-keyframes", type=int, default=25)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    from imanip.evaluation.rollout import EVAL_SEED_BASE, _episode_env, _episode_row
    from imanip.training.checkpoint import load_policy

    module, _ = load_policy(args.checkpoint)
    module.eval()
    skills = [s.strip() for s in args.skills.split(",") if s.strip()]
    env = _episode_env(skills[0], args.max_keyframes)
    t0 = time.perf_counter()
    _episode_row(module, env, skills[0], args.episodes, EVAL_SEED_BASE, max_keyframes=args.max_keyframes)
    warm_up = time.perf_counter() - t0
    env.close()

    profile = cProfile.Profile()
    episodes = {}
    for skill in skills:
        env = _episode_env(skill, args.max_keyframes)
        try:
            profile.enable()
            rows = [_episode_row(module, env, skill, i, EVAL_SEED_BASE, max_keyframes=args.max_keyframes)
                    for i in range(args.episodes)]
            profile.disable()
        finally:
            env.close()
        episodes[skill] = [dict(keyframes=r[2], reason=r[3] or "success", seconds=r[4]) for r in rows]
    seconds = stage_seconds(pstats.Stats(profile))
    total = seconds["episode"] or 1.0
    keyframes = sum(e["keyframes"] for rows in episodes.values() for e in rows)
    print(json.dumps(dict(
        seconds=seconds,
        share={k: round(v / total, 3) for k, v in seconds.items() if k != "episode"},
        keyframes=keyframes,
        seconds_per_keyframe=round(total / max(keyframes, 1), 3),
        warm_up_episode_s=round(warm_up, 2),
        episodes=episodes,
    )))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

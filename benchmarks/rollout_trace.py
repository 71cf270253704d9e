"""Closed-loop episodes of a policy, keyframe by keyframe, beside the expert's waypoints on
the same seed: where each prediction lands relative to the nearest waypoint (which one,
how far, the rotation between them), whether the robot reached it, and how the episode
ended. One JSON object per episode, then ``{"summary": ...}``.

    python benchmarks/rollout_trace.py runs/base5/policy.pt --skill turn_tap --episodes 3
    python benchmarks/rollout_trace.py runs/base5/policy.pt --skill meat_off_grill --episodes 8 --other-variations

With ``--other-variations`` the expert also runs every other variation of the skill on the
same seed (the same layout, another instruction), and each prediction that lies more than
``--far`` from every waypoint of its own expert is measured against those too: a failed
episode whose far predictions lie within ``--near`` of another variation's waypoints
carried out the skill on the object the instruction did not name (``other_object`` in the
summary); one whose far predictions lie near no variation's path is ``off_path``; one with
no far prediction stayed ``on_path`` (a miss of a few centimetres, or a task the expert's
poses did not solve).

The episodes are the evaluation's (seeds from ``EVAL_SEED_BASE``, variations cycled, the
same loop and stop rules through ``run_episode``'s hooks), so a trace explains a row of
``imanip eval``.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import torch
from tensordict import TensorDict


def _angle_deg(a, b) -> float:
    return 2.0 * math.degrees(math.acos(min(1.0, abs(float(np.dot(a, b))))))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--skill", required=True)
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--start", type=int, default=0, help="first episode index")
    p.add_argument("--max-keyframes", type=int, default=25)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--other-variations", action="store_true",
                   help="also compare the predictions with the expert's waypoints in the skill's other variations")
    p.add_argument("--far", type=float, default=0.10, help="metres from every own waypoint that count as off the path")
    p.add_argument("--near", type=float, default=0.04, help="metres to another variation's waypoint that count as on it")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)

    from imanip.data.recording import run_expert_dense
    from imanip.envs.maniskill_env import ManiSkillEnv
    from imanip.evaluation.rollout import EVAL_SEED_BASE, run_episode
    from imanip.registry import skills as suite
    from imanip.training.checkpoint import load_policy

    module, _ = load_policy(args.checkpoint)
    module.eval()
    env_id, count = suite().env_id(args.skill), suite().skill_class(args.skill).num_variations()
    expert_env = ManiSkillEnv(env_id, obs_mode="state", action_mode="keyframe")
    # as evaluation builds it (rollout._episode_env): a fresh scene per episode
    env = ManiSkillEnv(env_id, obs_mode="rgbd", action_mode="keyframe", max_keyframes=args.max_keyframes,
                       fresh_scene=True)
    summary = dict(episodes=0, success=0, ended={}, failures={})
    try:
        for i in range(args.start, args.start + args.episodes):
            seed, variation = EVAL_SEED_BASE + i, i % count
            expert_ok, traj, _ = run_expert_dense(expert_env, seed, variation)
            waypoints = traj.waypoint_targets
            others = {}
            if args.other_variations:
                for v in range(count):
                    if v != variation:
                        ok, other, _ = run_expert_dense(expert_env, seed, v)
                        if ok:
                            others[v] = [np.asarray(w[0]) for w in other.waypoint_targets]
            steps = []

            def note(td, action):
                pos, quat = action[:3].numpy(), action[3:7].numpy()
                dist = [float(np.linalg.norm(pos - w[0])) for w in waypoints]
                j = int(np.argmin(dist))
                tool = td["low_dim"][3:6].numpy()
                steps.append(dict(position=[round(float(x), 3) for x in pos], gripper_open=bool(action[7] > 0.5),
                                  ignore_collision=bool(action[8] > 0.5), nearest_waypoint=j,
                                  waypoint_distance_m=round(dist[j], 3),
                                  waypoint_rotation_deg=round(_angle_deg(quat, waypoints[j][1]), 1),
                                  waypoint_gripper_open=bool(waypoints[j][2]),
                                  tool_distance_m=round(float(np.linalg.norm(tool - pos)), 3)))
                if others and dist[j] > args.far:
                    v, d = min(((v, min(float(np.linalg.norm(pos - w)) for w in ws)) for v, ws in others.items()),
                               key=lambda item: item[1])
                    steps[-1].update(other_variation=v, other_distance_m=round(d, 3))

            def arrived(n, td):
                steps[n - 1]["reached"] = bool(td["reached"].item())

            success, _, reason, td = run_episode(module, env, seed, variation, on_action=note, on_step=arrived)
            ended = reason or "success"
            row = dict(episode=i, seed=seed, variation=variation, instruction=str(td["instruction"]),
                       expert_ok=expert_ok, waypoints=len(waypoints), success=success, ended=ended, keyframes=steps)
            summary["episodes"] += 1
            summary["success"] += int(success)
            summary["ended"][ended] = summary["ended"].get(ended, 0) + 1
            if not success and args.other_variations:
                row["failure"] = failure_kind(steps, args.far, args.near)
                summary["failures"][row["failure"]] = summary["failures"].get(row["failure"], 0) + 1
            print(json.dumps(row), flush=True)
    finally:
        env.close()
        expert_env.close()
    print(json.dumps(dict(summary=summary)), flush=True)
    return 0


def failure_kind(steps: list, far: float, near: float) -> str:
    """``on_path``, ``other_object`` or ``off_path`` for a failed episode's trace: whether
    its predictions far from its own expert's path lie (mostly) on another variation's."""
    away = [s for s in steps if s["waypoint_distance_m"] > far]
    if not away:
        return "on_path"
    on_other = sum(s.get("other_distance_m", float("inf")) <= near for s in away)
    return "other_object" if 2 * on_other > len(away) else "off_path"


if __name__ == "__main__":
    raise SystemExit(main())

"""Simulator speed on this machine: physics steps/s, keyframe moves/s, ms per RGB-D frame.

    python benchmarks/env_step.py [--task PickCube-v1] [--steps 500] [--moves 20] [--frames 50]

Prints one JSON object. Numbers vary with machine load: compare ratios from one run.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--task", default="PickCube-v1")
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--moves", type=int, default=20)
    parser.add_argument("--frames", type=int, default=50)
    args = parser.parse_args()

    from imanip.envs import ManiSkillEnv

    out = {"task": args.task, "threads": torch.get_num_threads()}

    env = ManiSkillEnv(args.task, obs_mode="state", action_mode="control", seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    qpos = env.base.agent.robot.get_qpos()[0, :8].numpy()
    raw = np.concatenate([qpos[:7], [1.0]]).astype(np.float32)
    t = time.perf_counter()
    for _ in range(args.steps):
        env.base.step(raw)
    out["physics_steps_per_s_raw"] = round(args.steps / (time.perf_counter() - t), 1)
    td = env.reset()
    action = torch.from_numpy(raw)
    t = time.perf_counter()
    for _ in range(args.steps):
        td = env.step(td.set("action", action))["next"]
    out["physics_steps_per_s_torchrl"] = round(args.steps / (time.perf_counter() - t), 1)
    out["torchrl_overhead_ratio"] = round(out["physics_steps_per_s_raw"] / out["physics_steps_per_s_torchrl"], 2)
    env.close()

    env = ManiSkillEnv(args.task, obs_mode="rgbd", action_mode="keyframe", seed=0)
    env.reset()
    ex = env.executor
    p0, q0 = ex.tcp_pose()
    moves, steps, reached = 0, 0, 0
    t = time.perf_counter()
    while moves < args.moves:
        target = p0 + rng.uniform([-0.15, -0.2, -0.1], [0.15, 0.2, 0.1])
        r = ex.move_to(target, q0, gripper_open=bool(moves % 2))
        moves += 1
        steps += r.steps
        reached += int(r.reached)
    dt = time.perf_counter() - t
    out["keyframe_moves_per_s"] = round(moves / dt, 2)
    out["keyframe_moves_reached"] = f"{reached}/{moves}"
    out["control_steps_per_move"] = round(steps / moves, 1)
    env.render_camera()
    t = time.perf_counter()
    for _ in range(args.frames):
        env.render_camera()
    out["ms_per_rgbd_frame"] = round(1000 * (time.perf_counter() - t) / args.frames, 1)
    out["camera"] = f"{env.camera.width}x{env.camera.height}"
    env.close()
    print(json.dumps(out))


if __name__ == "__main__":
    main()

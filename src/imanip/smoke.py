"""A rendered smoke rollout: the executor picks PickCube's cube and carries it to the goal.

It exercises the whole floor the project stands on (simulator, rendering, the TorchRL
adapter, motion planning) in a few seconds, and saves the front camera's frames.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .envs.geometry import axis_angle_quat, quat_multiply, quat_yaw
from .envs.maniskill_env import ManiSkillEnv


def pick_cube_keyframes(env) -> list[np.ndarray]:
    """Keyframe actions a scripted expert would give on PickCube-v1."""

    base = env.base
    cube = base.cube.pose
    cube_p = cube.p[0].cpu().numpy().astype(np.float64)
    # A cube looks the same every quarter turn: take the grasp yaw nearest to the gripper's.
    yaw = (quat_yaw(cube.q[0].cpu().numpy()) + np.pi / 4) % (np.pi / 2) - np.pi / 4
    down = np.array([0.0, 1.0, 0.0, 0.0])  # tcp z axis pointing at the table
    grasp_q = quat_multiply(axis_angle_quat([0, 0, 1], yaw), down)
    goal = base.goal_site.pose.p[0].cpu().numpy().astype(np.float64)

    def act(p, open_, ignore=1.0):
        return np.concatenate([p, grasp_q, [1.0 if open_ else 0.0, ignore]]).astype(np.float32)

    return [
        act(cube_p + [0, 0, 0.08], True),
        act(cube_p, False),
        act(cube_p + [0, 0, 0.10], False),
        act(goal, False),
    ]


def run_smoke(out: str | None = None, seed: int = 0, task: str = "PickCube-v1") -> dict:
    import torch
    from tensordict import TensorDict

    if task != "PickCube-v1":
        raise ValueError(f"smoke: only PickCube-v1 has a scripted rollout here, got {task!r}")
    t0 = time.perf_counter()
    env = ManiSkillEnv(task, obs_mode="rgbd", action_mode="keyframe", seed=seed)
    td = env.reset(TensorDict({"seed": torch.tensor(seed)}, []))
    frames = [td["rgb"]]
    moves = []
    for action in pick_cube_keyframes(env):
        td = env.step(td.set("action", torch.from_numpy(action)))["next"]
        moves.append(dict(reached=bool(td["reached"].item()), success=bool(td["success"].item())))
        frames.append(td["rgb"])
        if td["done"].item():
            break
    saved = None
    if out:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        Path(out).mkdir(parents=True, exist_ok=True)
        strip = torch.cat(frames, dim=2).permute(1, 2, 0).numpy()
        saved = str(Path(out) / f"smoke_{task}_seed{seed}.png")
        plt.imsave(saved, strip)
    result = dict(
        task=task,
        seed=seed,
        instruction=td["instruction"],
        keyframes=len(moves),
        reached=[m["reached"] for m in moves],
        success=moves[-1]["success"] if moves else False,
        seconds=round(time.perf_counter() - t0, 2),
        frames=saved,
    )
    env.close()
    return result


def main_json(**kwargs) -> str:
    return json.dumps(run_smoke(**kwargs))

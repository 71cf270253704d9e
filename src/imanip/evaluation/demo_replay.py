"""Open-loop replay: execute a dataset's recorded keyframe actions on their own scenes.

This checks the data, not a policy: if the keyframes of a demo, executed one after another
by the motion executor, do not solve the task they came from, no policy trained to predict
them can. Every episode is reset with its recorded seed and variation.
"""

from __future__ import annotations

from typing import Optional

import torch
from tensordict import TensorDict

from ..envs.maniskill_env import ManiSkillEnv
from ..models.actions import as_env_action
from ..registry import skills as suite


def episode_actions(dataset, episode: int) -> torch.Tensor:
    """The (K, 9) keyframe actions of one episode, in order, as the environment takes them."""
    data = dataset.data
    rows = (data["episode"] == episode) & data["is_keyframe_obs"]
    if not bool(rows.any()):
        raise KeyError(f"{dataset.skill}: no keyframe samples for episode {episode}")

    sel = data[rows]
    a = sel["action"][torch.argsort(sel["keyframe_idx"])]
    return as_env_action(TensorDict(
        dict(position=a["position"], quaternion=a["quaternion"], gripper_open=a["grip"].bool(),
             ignore_collision=a["collision"].bool()),
        batch_size=a.batch_size,
    ))


def replay_dataset(dataset, episodes: Optional[int] = None, max_keyframes: int = 25) -> dict:
    """Success of each recorded episode when its keyframes are replayed open loop."""

    meta = dataset.meta
    if "is_keyframe_obs" not in dataset.data.keys():
        raise KeyError(f"{dataset.skill}: samples lack 'is_keyframe_obs'; re-record the dataset")
    n = dataset.episodes() if episodes is None else min(int(episodes), dataset.episodes())
    env = ManiSkillEnv(suite().env_id(meta["skill"]), obs_mode="state", action_mode="keyframe",
                       max_keyframes=max_keyframes)
    per_episode, reasons = [], {}
    try:
        for ep in range(n):
            rows = dataset.data["episode"] == ep
            variation = int(dataset.data["variation"][rows][0])
            td = env.reset(TensorDict({"seed": torch.tensor(int(meta["seeds"][ep])),
                                       "variation": torch.tensor(variation)}, []))
            ok, status = False, "not solved"
            for action in episode_actions(dataset, ep):
                td = env.step(td.set("action", action))["next"]
                if bool(td["success"].item()):
                    ok = True
                    break
                if not bool(td["reached"].item()):
                    status = "unreachable"
            per_episode.append(ok)
            if not ok:
                reasons[status] = reasons.get(status, 0) + 1
    finally:
        env.close()
    return dict(skill=meta["skill"], success=sum(per_episode) / max(n, 1), episodes=n,
                per_episode=per_episode, failures=reasons)

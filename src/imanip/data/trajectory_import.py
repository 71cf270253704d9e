"""A ManiSkill trajectory file of one of the suite's tasks -> a keyframe dataset.

The stored simulator states are set again one by one, so a file from elsewhere (a ManiSkill
motion-planning demo of one of our skills, a converted file) becomes a keyframe dataset:
with our ``imanip/`` group (:mod:`imanip.data.maniskill_format`) the expert's waypoints are
the keyframes, without it PerAct's discovery on the dense trajectory finds them.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import torch
from tensordict import TensorDict

from ..envs.executor import GRIPPER_OPEN
from ..files import DataFileError
from ..registry import skills
from .maniskill_format import EXTRA, read_trajectories
from .recording import _make_env, build_samples, camera_meta, keyframe_targets
from .trajectory import DenseTrajectory


def _state_at(states, t: int):
    if isinstance(states, dict):
        return {k: _state_at(v, t) for k, v in states.items()}
    return torch.as_tensor(np.asarray(states[t]))[None]


def trajectories_to_dataset(path: str | os.PathLike, augment_every: int = 10, voxel_size: int = 100,
                            skill: Optional[str] = None, progress: Optional[Callable[[int, int], None]] = None):
    """Rebuild keyframe samples from a ManiSkill trajectory file of one of the suite's tasks.

    Every stored simulator state is set again to recover the dense trajectory (joints,
    tool pose, gripper command); keyframes come from our ``imanip/`` waypoints when the file
    has them, else from PerAct's discovery; the stored frames are rendered from our camera.
    Returns ``(samples, meta)`` for :class:`~imanip.data.dataset.KeyframeDataset`.
    """
    doc, episodes = read_trajectories(path)
    env_id = doc["env_info"].get("env_id")
    if not env_id:
        raise DataFileError(f"{Path(path).with_suffix('.json')}: env_info has no env_id")

    suite = skills()
    name = skill or next((k for k, v in suite.env_ids.items() if v == env_id), None)
    if name is None:
        raise ValueError(f"{path}: task {env_id!r} is not one of the suite's skills {sorted(suite.classes)}")
    env = _make_env(env_id, None)
    try:
        bounds = env.bounds.as_tuple()
        base = env.base
        chunks, seeds, instructions, episode_keyframes, sources = [], [], [], [], []
        for i, ep in enumerate(episodes):
            extra = ep.get(EXTRA)
            reset = dict(ep.get("reset_kwargs") or {})
            seed = int(reset.get("seed", ep.get("episode_seed", 0)))
            variation = (reset.get("options") or {}).get("variation")
            data = {"seed": torch.tensor(seed)}
            if variation is not None:
                data["variation"] = torch.tensor(int(variation))
            env.reset(TensorDict(data, []))
            steps = len(ep["actions"])
            traj = DenseTrajectory()
            grip = extra["gripper_open"] if extra else None
            ignore = extra["ignore_collision"] if extra else None
            for t in range(steps + 1):
                base.set_state_dict(_state_at(ep["env_states"], t))
                if grip is not None:
                    opened = bool(grip[t])
                else:  # the gripper command of the step that led here (open at the start)
                    opened = t == 0 or float(ep["actions"][t - 1][-1]) >= GRIPPER_OPEN - 1e-6
                traj.record(base, opened, bool(ignore[t]) if ignore is not None else True)
            if extra is not None:
                keys = [int(k) for k in extra["keyframes"]]
                targets = [(extra["target_position"][j], extra["target_quaternion"][j],
                            bool(extra["target_gripper_open"][j]), bool(extra["target_ignore_collision"][j]))
                           for j in range(len(keys))]
                sources.append("waypoints")
            else:
                keys, targets = keyframe_targets(traj, "heuristic", env.executor.n_arm)
                sources.append("heuristic")
            td = build_samples(env, traj, keys, targets, i, augment_every, bounds, voxel_size, env.max_keyframes)
            chunks.append(td)
            seeds.append(seed)
            instructions.append(base.instruction)
            episode_keyframes.append(keys)
            if progress is not None:
                progress(i + 1, len(episodes))
        meta = dict(
            skill=suite.skill_class(name).skill_name, env_id=env_id, episodes=len(episodes), seeds=seeds,
            instructions=instructions, keyframes=episode_keyframes,
            keyframe_source=sources[0] if len(set(sources)) == 1 else "mixed",
            augment_every=augment_every, voxel_size=voxel_size, bounds=list(bounds), camera=camera_meta(env),
            max_keyframes=env.max_keyframes, imported_from=str(path),
        )
        return torch.cat(chunks), meta
    finally:
        env.close()

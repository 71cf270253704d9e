"""Demonstrations in ManiSkill's trajectory format (``NAME.h5`` + ``NAME.json``), both ways.

The layout is the one ManiSkill's ``RecordEpisode`` writes, so its own tools read our demos
(``python -m mani_skill.trajectory.replay_trajectory`` to convert observation or control
modes, ``convert_to_lerobot`` downstream)::

    NAME.h5   traj_<i>/actions (T, A) float32   the joint commands (pd_joint_pos)
              traj_<i>/terminated, truncated, success (T,) bool
              traj_<i>/env_states/{actors,articulations}/<name> (T + 1, ...)
              traj_<i>/imanip/...   what ManiSkill has no place for: the expert's
                                    waypoints (keyframe targets), per step collision flags
    NAME.json env_info (env_id, env_kwargs, max_episode_steps), source_type,
              episodes: episode_id, episode_seed, reset_kwargs, control_mode, elapsed_steps,
              success

``RecordEpisode`` itself is not used while recording: our recorder runs attempts in several
processes and keeps only the demos that succeed, and a wrapper writes every episode of its
own process. A file written here and one written by ``RecordEpisode`` read the same.

This module is the file layout alone; :mod:`imanip.data.trajectory_import` turns such a
file back into a keyframe dataset.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..files import DataFileError, atomic_write_text, temp_beside

SOURCE_TYPE = "motionplanning"
EXTRA = "imanip"


def episode_record(traj, seed: int, variation: int, control_mode: str, keyframes: list, targets: list) -> dict:
    """One recorded demo (a dense :class:`~imanip.data.trajectory.DenseTrajectory`) as plain arrays."""
    if not traj.dense:
        raise ValueError("episode_record: the trajectory was recorded without dense=True (no actions or states)")
    if len(traj.actions) != len(traj) - 1 or len(traj.state_dicts) != len(traj):
        raise ValueError(f"episode_record: {len(traj)} states need {len(traj) - 1} actions, "
                         f"got {len(traj.actions)} actions and {len(traj.state_dicts)} state dicts")
    return dict(
        seed=int(seed), variation=int(variation), control_mode=control_mode,
        actions=np.stack(traj.actions).astype(np.float32),
        success=np.asarray(traj.success, dtype=bool),
        env_states=_stack([s for s in traj.state_dicts]),
        gripper_open=np.asarray(traj.gripper_open, dtype=bool),
        ignore_collision=np.asarray(traj.ignore_collision, dtype=bool),
        keyframes=np.asarray(keyframes, dtype=np.int64),
        target_position=np.stack([np.asarray(t[0], dtype=np.float64) for t in targets]),
        target_quaternion=np.stack([np.asarray(t[1], dtype=np.float64) for t in targets]),
        target_gripper_open=np.asarray([bool(t[2]) for t in targets]),
        target_ignore_collision=np.asarray([bool(t[3]) for t in targets]),
    )


def _stack(states: list):
    if isinstance(states[0], dict):
        return {k: _stack([s[k] for s in states]) for k in states[0]}
    return np.stack(states)


def env_info(gym_env, env_id: str) -> dict:
    """The ``env_info`` block: what ``gym.make`` needs to rebuild the task (JSON values only;
    our camera override is a sapien pose and stays out, ManiSkill's default camera is used)."""
    spec = getattr(gym_env, "spec", None)
    kwargs = dict(getattr(spec, "kwargs", None) or {})
    plain = {k: v for k, v in kwargs.items() if _is_json(v)}
    from mani_skill.utils import gym_utils

    return dict(env_id=env_id, env_kwargs=plain,
                max_episode_steps=gym_utils.find_max_episode_steps_value(gym_env))


def _is_json(value) -> bool:
    try:
        json.dumps(value)
    except (TypeError, ValueError):
        return False
    return True


def write_trajectories(path: str | os.PathLike, episodes: list[dict], info: dict, overwrite: bool = False,
                       source_desc: str = "imanip scripted expert through mplib (pd_joint_pos)") -> Path:
    """Write ``path`` (``.h5``) and its ``.json``; both appear whole or not at all."""
    import h5py

    path = Path(path)
    if path.suffix != ".h5":
        raise ValueError(f"{path}: a ManiSkill trajectory file ends in .h5")
    json_path = path.with_suffix(".json")
    for p in (path, json_path):
        if p.exists() and not overwrite:
            raise FileExistsError(f"{p} exists; pass --overwrite to replace it")
    if not episodes:
        raise ValueError(f"{path}: no episodes to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    records = []
    # The .json is written once the .h5 is complete and before the .h5 is renamed into place.
    with temp_beside(path, ".h5") as tmp:
        with h5py.File(tmp, "w", track_order=True) as f:
            for i, ep in enumerate(episodes):
                g = f.create_group(f"traj_{i}", track_order=True)
                steps = len(ep["actions"])
                g.create_dataset("actions", data=ep["actions"], dtype=np.float32)
                # ManiSkill's tasks terminate on success; a demo is never cut by time.
                g.create_dataset("terminated", data=ep["success"], dtype=bool)
                g.create_dataset("truncated", data=np.zeros(steps, dtype=bool), dtype=bool)
                g.create_dataset("success", data=ep["success"], dtype=bool)
                _write_nested(g, "env_states", ep["env_states"])
                extra = g.create_group(EXTRA)
                for key in ("gripper_open", "ignore_collision", "keyframes", "target_position",
                            "target_quaternion", "target_gripper_open", "target_ignore_collision"):
                    extra.create_dataset(key, data=ep[key])
                extra.attrs["variation"] = int(ep["variation"])
                records.append(dict(
                    episode_id=i, episode_seed=int(ep["seed"]),
                    reset_kwargs=dict(seed=int(ep["seed"]), options=dict(variation=int(ep["variation"]))),
                    control_mode=ep["control_mode"], elapsed_steps=steps,
                    success=bool(ep["success"][-1]) if steps else False, info={},
                ))
        doc = dict(env_info=info, source_type=SOURCE_TYPE, source_desc=source_desc, episodes=records)
        atomic_write_text(json_path, json.dumps(doc, indent=2))
    return path


def _write_nested(group, key: str, data) -> None:
    if isinstance(data, dict):
        sub = group.create_group(key, track_order=True)
        for k, v in data.items():
            _write_nested(sub, k, v)
    else:
        group.create_dataset(key, data=np.asarray(data))


def _read_nested(node):
    import h5py

    if isinstance(node, h5py.Dataset):
        return node[()]
    return {k: _read_nested(node[k]) for k in node.keys()}


def read_trajectories(path: str | os.PathLike) -> tuple[dict, list[dict]]:
    """``(json document, episodes)``: each episode its JSON record plus ``actions``,
    ``env_states`` (nested arrays) and, when present, our ``imanip`` extras."""
    import h5py

    path = Path(path)
    json_path = path.with_suffix(".json")
    for p in (path, json_path):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such file (a ManiSkill trajectory is NAME.h5 beside NAME.json)")
    try:
        doc = json.loads(json_path.read_text())
    except json.JSONDecodeError as exc:
        raise DataFileError(f"{json_path}: not JSON ({exc})") from exc
    for key in ("env_info", "episodes"):
        if key not in doc:
            raise DataFileError(f"{json_path}: not a ManiSkill trajectory description (no {key!r})")
    episodes = []
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise DataFileError(f"{path}: not an HDF5 file ({exc})") from exc
    with f:
        for record in doc["episodes"]:
            name = f"traj_{record['episode_id']}"
            if name not in f:
                raise DataFileError(f"{path}: {json_path.name} lists episode {record['episode_id']}, the file has no {name}")
            g = f[name]
            if "env_states" not in g:
                raise DataFileError(f"{path}: {name} has no env_states; re-record it with environment states "
                                    "(ManiSkill: RecordEpisode(record_env_state=True))")
            ep = dict(record, actions=g["actions"][()], env_states=_read_nested(g["env_states"]))
            if EXTRA in g:
                ep[EXTRA] = dict(_read_nested(g[EXTRA]), variation=int(g[EXTRA].attrs.get("variation", 0)))
            steps = len(ep["actions"])
            lengths = {len(v) for v in _leaves(ep["env_states"])}
            if lengths != {steps + 1}:
                raise DataFileError(f"{path}: {name} has {steps} actions but env_states of lengths {sorted(lengths)} "
                                    f"(expected {steps + 1})")
            episodes.append(ep)
    return doc, episodes


def _leaves(data):
    if isinstance(data, dict):
        for v in data.values():
            yield from _leaves(v)
    else:
        yield data

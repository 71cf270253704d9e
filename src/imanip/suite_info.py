"""What ``imanip skills`` reports: each skill's variations, instructions and horizon."""

from __future__ import annotations

import numpy as np

from .data.recording import keyframes_of, run_expert_dense
from .envs.maniskill_env import ManiSkillEnv
from .registry import skills


def measure_keyframes(skill: str, seeds: int) -> float:
    """Mean discovered keyframes over ``seeds`` expert demos (no rendering)."""

    env = ManiSkillEnv(skills().env_id(skill), obs_mode="state", action_mode="keyframe")
    counts = []
    try:
        for seed in range(seeds):
            ok, traj, _ = run_expert_dense(env, seed)
            if ok:
                counts.append(len(keyframes_of(traj, env.executor.n_arm)))
    finally:
        env.close()
    return float(np.mean(counts)) if counts else float("nan")


def describe_skills(measure_seeds: int = 3) -> list[dict]:
    from .envs.skill import horizon_class  # the skill base class imports the simulator

    suite = skills()
    rows = []
    for name, cls in suite.classes.items():
        mean = round(measure_keyframes(name, measure_seeds), 2) if measure_seeds > 0 else None
        rows.append(
            dict(
                name=name,
                env_id=suite.env_id(name),
                variation_types=[cls.variation_type],
                variation_type=cls.variation_type,
                variation_count=cls.num_variations(),
                instruction_templates=list(cls.instruction_templates),
                horizon=horizon_class(mean) if mean is not None and mean == mean else cls.horizon,
                declared_horizon=cls.horizon,
                mean_keyframes=mean,
            )
        )
    return rows

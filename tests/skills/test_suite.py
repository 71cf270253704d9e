"""Every skill of the suite: registered, seeded expert succeeds, doing nothing fails."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

import imanip_envs
from imanip.envs import ManiSkillEnv

pytestmark = pytest.mark.sim

SKILLS = sorted(imanip_envs.SKILLS)


def _env(skill, obs_mode="state"):
    return ManiSkillEnv(imanip_envs.env_id(skill), obs_mode=obs_mode, action_mode="keyframe")


def run_expert(env, seed, variation=None):
    data = {"seed": torch.tensor(seed)}
    if variation is not None:
        data["variation"] = torch.tensor(variation)
    td = env.reset(TensorDict(data, []))
    for wp in env.base.expert():
        td = env.step(td.set("action", torch.from_numpy(wp.as_action())))["next"]
        if td["done"].item():
            break
    return td


@pytest.mark.parametrize("skill", SKILLS)
def test_skill_metadata(skill):
    cls = imanip_envs.SKILLS[skill]
    assert cls.variation_type and cls.instruction_templates
    assert cls.num_variations() >= 2
    instructions = {cls.instruction_for(v) for v in range(cls.num_variations())}
    assert len(instructions) == cls.num_variations(), "every variation has its own instruction"
    assert cls.horizon in ("short", "medium", "long")


# stack_blocks' expert places three blocks one after another (20 s): slow.
@pytest.mark.parametrize("skill", [pytest.param(s, marks=pytest.mark.slow) if s == "stack_blocks" else s for s in SKILLS])
def test_expert_succeeds_and_doing_nothing_fails(simulator, skill):
    env = _env(skill)
    td = run_expert(env, seed=0)
    assert td["success"].item(), f"{skill}: expert failed on seed 0"
    # Doing nothing: hold the start pose, gripper open, for a few keyframes.
    td = env.reset(TensorDict({"seed": torch.tensor(0)}, []))
    p, q = env.executor.tcp_pose()
    hold = torch.from_numpy(np.concatenate([p, q, [1.0, 1.0]]).astype(np.float32))
    for _ in range(3):
        td = env.step(td.set("action", hold))["next"]
    assert not td["success"].item(), f"{skill}: succeeded without doing anything"
    env.close()


@pytest.mark.parametrize("skill", SKILLS)
def test_variation_from_reset_options(simulator, skill):
    env = _env(skill)
    count = imanip_envs.SKILLS[skill].num_variations()
    for v in {0, count - 1}:
        td = env.reset(TensorDict({"seed": torch.tensor(1), "variation": torch.tensor(v)}, []))
        assert td["variation"].item() == v
        assert td["instruction"] == imanip_envs.SKILLS[skill].instruction_for(v)
        assert td["skill"] == skill
    with pytest.raises(ValueError, match="variation must be in"):
        env.reset(TensorDict({"seed": torch.tensor(1), "variation": torch.tensor(count)}, []))
    env.close()


@pytest.mark.parametrize("skill", ["open_drawer", "slide_block", "turn_tap"])
def test_naming_the_seeds_own_variation_rebuilds_the_same_scene(simulator, skill):
    """A demo is replayed from its seed and variation: naming the variation must not move anything."""
    env = _env(skill)
    td = env.reset(TensorDict({"seed": torch.tensor(7)}, []))
    drawn, state = td["variation"].item(), td["state"].clone()
    again = env.reset(TensorDict({"seed": torch.tensor(7), "variation": torch.tensor(drawn)}, []))
    assert torch.equal(again["state"], state)
    env.close()

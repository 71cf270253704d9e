import numpy as np
import pytest
import torch
from tensordict import TensorDict

from imanip.envs import ManiSkillEnv

pytestmark = pytest.mark.sim


def test_each_placement_opens_its_own_drawer(simulator):
    env = ManiSkillEnv("imanip/OpenDrawer-v1", obs_mode="state", action_mode="keyframe")
    for v, placement in enumerate(["bottom", "middle", "top"]):
        td = env.reset(TensorDict({"seed": torch.tensor(5), "variation": torch.tensor(v)}, []))
        assert td["instruction"] == f"open the {placement} drawer"
        for wp in env.base.expert():
            td = env.step(td.set("action", torch.from_numpy(wp.as_action())))["next"]
        qpos = env.base.cabinet.get_qpos()[0].numpy()
        assert td["success"].item()
        assert qpos[v] >= 0.15 and np.all(np.delete(qpos, v) < 0.02), qpos
    env.close()


def test_placements_look_different(simulator):
    """The target drawer's handle sits at a different image height per placement."""
    env = ManiSkillEnv("imanip/OpenDrawer-v1", obs_mode="rgbd", action_mode="keyframe")
    tops = []
    for v in range(3):
        env.reset(TensorDict({"seed": torch.tensor(2), "variation": torch.tensor(v)}, []))
        from imanip_envs.cabinet import handle_world_pose

        p, _ = handle_world_pose(env.base.cabinet, v)
        tops.append(p[2])
    assert tops[0] < tops[1] < tops[2]
    env.close()

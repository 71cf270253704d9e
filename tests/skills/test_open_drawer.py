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
    """The named drawer's handle is in view, higher in the image for a higher drawer, and
    dark handle pixels are where the projection puts it."""
    from imanip_envs.cabinet import handle_world_pose
    from skill_helpers import mean_colour, pixel

    env = ManiSkillEnv("imanip/OpenDrawer-v1", obs_mode="rgbd", action_mode="keyframe")
    rows = []
    for v in range(3):
        td = env.reset(TensorDict({"seed": torch.tensor(2), "variation": torch.tensor(v)}, []))
        p, _ = handle_world_pose(env.base.cabinet, v)
        col, row = pixel(td, p)
        assert 0 <= col < 128 and 0 <= row < 128, "the target handle is in the front image"
        assert mean_colour(td, p, r=0).max() < 90, "the handle is dark against the wood"
        rows.append(row)
    assert rows[0] > rows[1] > rows[2]  # image rows grow downwards
    env.close()

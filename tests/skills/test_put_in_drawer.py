import numpy as np
import pytest
import torch
from tensordict import TensorDict

from imanip.envs import ManiSkillEnv
from imanip_envs.cabinet import FLOOR_TOP, PLACEMENTS, drawer_to_world, handle_world_pose
from imanip_envs.put_in_drawer import HALF
from imanip_envs.toy_blocks import place

pytestmark = pytest.mark.sim


@pytest.mark.slow
def test_item_goes_into_the_named_drawer(simulator):
    env = ManiSkillEnv("imanip/PutInDrawer-v1", obs_mode="state", action_mode="keyframe")
    base = env.base
    for v, placement in enumerate(PLACEMENTS):
        td = env.reset(TensorDict({"seed": torch.tensor(7), "variation": torch.tensor(v)}, []))
        assert td["instruction"] == f"put the item in the {placement} drawer"
        for wp in base.expert():
            td = env.step(td.set("action", torch.from_numpy(wp.as_action())))["next"]
            if td["done"].item():
                break
        assert td["success"].item(), placement
        qpos = base.cabinet.get_qpos()[0].numpy()
        assert qpos[v] >= 0.15 and np.all(np.delete(qpos, v) < 0.02), qpos
        local = base.item_in_drawer()
        assert abs(local[2]) < 0.03, local
    env.close()


def test_success_only_for_the_named_drawer(simulator):
    """With every drawer open, the item in drawer j counts for variation j alone."""
    env = ManiSkillEnv("imanip/PutInDrawer-v1", obs_mode="state", action_mode="keyframe")
    base = env.base
    for v in range(len(PLACEMENTS)):
        env.reset(TensorDict({"seed": torch.tensor(2), "variation": torch.tensor(v)}, []))
        assert not base.evaluate()["success"].item()
        base.cabinet.set_qpos(torch.full((1, len(PLACEMENTS)), 0.17))
        for j in range(len(PLACEMENTS)):
            p = drawer_to_world(base.cabinet, j, [0.02, -0.03, FLOOR_TOP + HALF + 0.001])
            place(base.item, p[0], p[1], p[2], base.cabinet_yaw)
            assert base.evaluate()["success"].item() == (j == v), (v, j)
        # On top of the cabinet, or back on the table: not in any drawer.
        place(base.item, 0.05, -0.2, HALF)
        assert not base.evaluate()["success"].item()
    env.close()


def test_placements_are_distinct_and_item_visible(simulator):
    """The named drawer's handle is higher per placement, and the item shows in the image."""
    env = ManiSkillEnv("imanip/PutInDrawer-v1", obs_mode="rgbd", action_mode="keyframe")
    heights = []
    for v in range(len(PLACEMENTS)):
        td = env.reset(TensorDict({"seed": torch.tensor(3), "variation": torch.tensor(v)}, []))
        heights.append(handle_world_pose(env.base.cabinet, env.base.target)[0][2])
        rgb = td["rgb"].permute(1, 2, 0).numpy().astype(np.int32)
        # The item is the only strongly blue thing in the scene.
        blue = (rgb[..., 2] > 150) & (rgb[..., 2] > rgb[..., 0] + 80) & (rgb[..., 2] > rgb[..., 1] + 40)
        assert blue.sum() >= 6, blue.sum()
    assert heights[0] < heights[1] < heights[2]
    env.close()

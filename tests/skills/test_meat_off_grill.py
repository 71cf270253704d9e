import numpy as np
import pytest
import torch
from tensordict import TensorDict

from imanip.envs import ManiSkillEnv

pytestmark = pytest.mark.sim

ENV_ID = "imanip/MeatOffGrill-v1"


def _project(td, point):
    cam2world = td["extrinsics"].cpu().numpy().astype(np.float64)
    k = td["intrinsics"].cpu().numpy().astype(np.float64)
    cam = np.linalg.inv(cam2world) @ np.append(point, 1.0)
    uv = k @ cam[:3]
    return np.round(uv[:2] / uv[2]).astype(int)


def test_each_category_takes_its_own_item(simulator):
    env = ManiSkillEnv(ENV_ID, obs_mode="state", action_mode="keyframe")
    for v, item in enumerate(["chicken", "steak"]):
        td = env.reset(TensorDict({"seed": torch.tensor(6), "variation": torch.tensor(v)}, []))
        assert td["instruction"] == f"take the {item} off the grill"
        for wp in env.base.expert():
            td = env.step(td.set("action", torch.from_numpy(wp.as_action())))["next"]
            if td["done"].item():
                break
        assert td["success"].item()
        other = "steak" if item == "chicken" else "chicken"
        assert bool(env.base.on_table_beside(item)) and bool(env.base.on_grill(other))
    env.close()


def test_both_items_are_visible_and_look_different(simulator):
    """Chicken renders golden (green about as strong as red), steak red (green much weaker)."""
    env = ManiSkillEnv(ENV_ID, obs_mode="rgbd", action_mode="keyframe")
    for seed in range(3):
        td = env.reset(TensorDict({"seed": torch.tensor(seed)}, []))
        img = td["rgb"].permute(1, 2, 0).cpu().numpy().astype(np.float64)
        ratios = {}
        for name, actor in env.base.items.items():
            u, v = _project(td, actor.pose.p[0].cpu().numpy())
            assert 0 <= u < 128 and 0 <= v < 128
            r, g, _ = img[v - 1 : v + 2, u - 1 : u + 2].reshape(-1, 3).mean(0)
            ratios[name] = g / r
        assert ratios["chicken"] > 0.75 and ratios["steak"] < 0.6, ratios
        assert bool(env.base.on_grill("chicken")) and bool(env.base.on_grill("steak"))
        assert not td["success"].item()
    env.close()


def test_shapes_differ():
    """Chicken is a capsule lying across the bars, steak a flat slab: the category is a shape."""
    from imanip_envs import meat_off_grill as m

    assert m.ITEMS == ("chicken", "steak")
    assert m.ITEM_REST_Z["chicken"] > m.ITEM_REST_Z["steak"] * 1.5


def test_taking_the_wrong_item_fails(simulator):
    from mani_skill.utils.structs.pose import Pose

    from imanip_envs.meat_off_grill import ITEM_REST_Z

    env = ManiSkillEnv(ENV_ID, obs_mode="state", action_mode="keyframe")
    env.reset(TensorDict({"seed": torch.tensor(1), "variation": torch.tensor(0)}, []))
    base = env.base
    g = base.grill.pose.p[0].cpu().numpy()
    p = torch.tensor([[g[0] - 0.2, g[1], ITEM_REST_Z["steak"]]], dtype=torch.float32)
    base.items["steak"].set_pose(Pose.create_from_pq(p, torch.tensor([[1.0, 0.0, 0.0, 0.0]])))
    info = base.evaluate()
    assert not info["success"].item() and not info["target_taken"].item()
    env.close()

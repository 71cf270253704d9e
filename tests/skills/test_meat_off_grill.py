import pytest
import torch

from imanip.envs import ManiSkillEnv

from skill_helpers import mean_colour, pixel, reset, run_expert

pytestmark = pytest.mark.sim

ENV_ID = "imanip/MeatOffGrill-v1"


def test_each_category_takes_its_own_item(simulator):
    env = ManiSkillEnv(ENV_ID, obs_mode="state", action_mode="keyframe")
    for v, item in enumerate(["chicken", "steak"]):
        td = reset(env, 6, v)
        assert td["instruction"] == f"take the {item} off the grill"
        td, _ = run_expert(env, td)
        assert td["success"].item()
        other = "steak" if item == "chicken" else "chicken"
        assert bool(env.base.on_table_beside(item)) and bool(env.base.on_grill(other))
    env.close()


def test_both_items_are_visible_and_look_different(simulator):
    """Chicken renders golden (green about as strong as red), steak red (green much weaker)."""
    env = ManiSkillEnv(ENV_ID, obs_mode="rgbd", action_mode="keyframe")
    for seed in range(3):
        td = reset(env, seed)
        ratios = {}
        for name, actor in env.base.items.items():
            point = actor.pose.p[0].cpu().numpy()
            u, v = pixel(td, point)
            assert 0 <= u < 128 and 0 <= v < 128
            r, g, _ = mean_colour(td, point)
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
    reset(env, 1, 0)
    base = env.base
    g = base.grill.pose.p[0].cpu().numpy()
    p = torch.tensor([[g[0] - 0.2, g[1], ITEM_REST_Z["steak"]]], dtype=torch.float32)
    base.items["steak"].set_pose(Pose.create_from_pq(p, torch.tensor([[1.0, 0.0, 0.0, 0.0]])))
    info = base.evaluate()
    assert not info["success"].item() and not info["target_taken"].item()
    env.close()

import numpy as np
import pytest

from imanip.envs import ManiSkillEnv
from imanip_envs.slide_block import TARGET_COLORS, TARGET_HALF

from skill_helpers import looks_like, mean_colour, reset, rgbd_env_fixture, run_expert, window_fits

pytestmark = pytest.mark.sim

ENV_ID = "imanip/SlideBlock-v1"

rgbd_env = rgbd_env_fixture(ENV_ID)


def test_all_four_targets_visible_in_their_colours(rgbd_env):
    env = rgbd_env
    layouts = []
    for seed in (0, 1):
        td = reset(env, seed)
        for name, square in zip(TARGET_COLORS, env.base.targets):
            p = square.pose.p[0].numpy()
            assert window_fits(td, p), "point outside the image"
            assert looks_like(mean_colour(td, p), name, half_tones=False), name
        layouts.append(np.stack([s.pose.p[0, :2].numpy() for s in env.base.targets]))
    assert not np.allclose(layouts[0], layouts[1], atol=0.02), "the layout is randomised"


def test_each_colour_slides_the_block_onto_its_own_target(simulator):
    env = ManiSkillEnv(ENV_ID, obs_mode="state", action_mode="keyframe")
    for v, name in enumerate(TARGET_COLORS):
        td = reset(env, 7, v)
        assert td["instruction"] == f"slide the block to {name} target"
        start_z = env.base.block.pose.p[0, 2].item()
        td, waypoints = run_expert(env, td, stop_at_done=False)
        assert not any(wp.gripper_open for wp in waypoints), (
            "the block is pushed with closed fingers, never grasped"
        )
        assert td["success"].item(), name
        block = env.base.block.pose.p[0].numpy()
        assert abs(block[2] - start_z) < 0.005, "the block slid, it was not lifted"
        for other, square in zip(TARGET_COLORS, env.base.targets):
            d = np.abs(block[:2] - square.pose.p[0, :2].numpy())
            assert np.all(d <= TARGET_HALF) == (other == name), other
    env.close()

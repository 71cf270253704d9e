import numpy as np
import pytest

from imanip.envs import ManiSkillEnv
from imanip_envs.colors import COLOR_NAMES
from imanip_envs.drag_stick import SQUARE_HALF

from skill_helpers import looks_like, mean_colour, reset, rgbd_env_fixture, run_expert, window_fits

pytestmark = pytest.mark.sim

ENV_ID = "imanip/DragStick-v1"

rgbd_env = rgbd_env_fixture(ENV_ID)


def test_target_square_shows_the_variation_colour(rgbd_env):
    env = rgbd_env
    seen = []
    for v, name in enumerate(COLOR_NAMES):
        td = reset(env, 3, v)
        assert td["instruction"] == f"use the stick to drag the cube onto the {name} target"
        assert env.base.distractor_color != name
        target, distractor = env.base.target.pose.p[0].numpy(), env.base.distractor.pose.p[0].numpy()
        assert window_fits(td, target), "point outside the image"
        rgb = mean_colour(td, target)
        assert looks_like(rgb, name), (name, rgb)
        assert window_fits(td, distractor), "point outside the image"
        assert looks_like(mean_colour(td, distractor), env.base.distractor_color)
        seen.append(rgb)
    seen = np.stack(seen)
    gaps = np.linalg.norm(seen[:, None] - seen[None], axis=-1) + np.eye(len(seen)) * 1e3
    assert gaps.min() > 20, "every colour renders distinguishably"


def test_cube_is_dragged_onto_the_target_not_the_distractor(simulator):
    env = ManiSkillEnv(ENV_ID, obs_mode="state", action_mode="keyframe")
    for seed, v in ((2, 0), (5, 19)):
        td = reset(env, seed, v)
        cube0 = env.base.cube.pose.p[0].numpy().copy()
        assert cube0[0] > 0.2, "the cube starts beyond the gripper's reach"
        td, _ = run_expert(env, td, stop_at_done=False)
        assert td["success"].item()
        cube = env.base.cube.pose.p[0, :2].numpy()
        assert np.all(np.abs(cube - env.base.target.pose.p[0, :2].numpy()) <= SQUARE_HALF)
        assert not np.all(np.abs(cube - env.base.distractor.pose.p[0, :2].numpy()) <= SQUARE_HALF)
        assert env.base.agent.is_grasping(env.base.stick).item(), "the stick did the dragging"
    env.close()

import numpy as np
import pytest
import torch

from imanip.envs import ManiSkillEnv

from skill_helpers import pixel, reset, run_expert, window

pytestmark = pytest.mark.sim

ENV_ID = "imanip/TurnTap-v1"


def test_each_side_turns_its_own_handle(simulator):
    env = ManiSkillEnv(ENV_ID, obs_mode="state", action_mode="keyframe")
    for v, side in enumerate(["left", "right"]):
        td = reset(env, 4, v)
        assert td["instruction"] == f"turn {side} tap"
        td, _ = run_expert(env, td)
        assert td["success"].item()
        angles = {s: abs(float(a)) for s, a in env.base.handle_angles().items()}
        other = "right" if side == "left" else "left"
        assert angles[side] >= np.radians(60) and angles[other] < np.radians(5), angles
    env.close()


def test_left_is_the_robots_left_and_the_images_right(simulator):
    """Both handles are in view; the left one (world +y) lies on the image's right half."""
    env = ManiSkillEnv(ENV_ID, obs_mode="rgbd", action_mode="keyframe")
    for seed in range(3):
        td = reset(env, seed)
        left, right = env.base.handle_position("left"), env.base.handle_position("right")
        assert left[1] > right[1]
        (ul, _), (ur, _) = pixel(td, left), pixel(td, right)
        assert ul > 64 > ur, (ul, ur)
        for handle in (left, right):
            pixels = window(td, handle, r=2)
            dark_grey = (pixels.max(1) < 110) & (pixels.max(1) - pixels.min(1) < 15)
            assert dark_grey.sum() >= 5, "the handle's dark grey is visible where it is"
    env.close()


def test_turning_the_wrong_handle_fails(simulator):
    env = ManiSkillEnv(ENV_ID, obs_mode="state", action_mode="keyframe")
    reset(env, 0, 0)
    base = env.base
    qpos = torch.zeros((1, len(base.tap.active_joints)))
    qpos[0, base.joint_index["right"]] = np.pi / 2
    base.tap.set_qpos(qpos)
    assert not base.evaluate()["success"].item()
    qpos[0, base.joint_index["left"]] = np.pi / 2
    base.tap.set_qpos(qpos)
    assert not base.evaluate()["success"].item(), "both turned is not turning the left one"
    qpos[0, base.joint_index["right"]] = 0.0
    base.tap.set_qpos(qpos)
    assert base.evaluate()["success"].item()
    env.close()

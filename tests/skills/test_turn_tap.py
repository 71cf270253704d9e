import numpy as np
import pytest
import torch
from tensordict import TensorDict

from imanip.envs import ManiSkillEnv

pytestmark = pytest.mark.sim

ENV_ID = "imanip/TurnTap-v1"


def _project(td, point):
    cam2world = td["extrinsics"].cpu().numpy().astype(np.float64)
    k = td["intrinsics"].cpu().numpy().astype(np.float64)
    cam = np.linalg.inv(cam2world) @ np.append(point, 1.0)
    uv = k @ cam[:3]
    return np.round(uv[:2] / uv[2]).astype(int)


def test_each_side_turns_its_own_handle(simulator):
    env = ManiSkillEnv(ENV_ID, obs_mode="state", action_mode="keyframe")
    for v, side in enumerate(["left", "right"]):
        td = env.reset(TensorDict({"seed": torch.tensor(4), "variation": torch.tensor(v)}, []))
        assert td["instruction"] == f"turn {side} tap"
        for wp in env.base.expert():
            td = env.step(td.set("action", torch.from_numpy(wp.as_action())))["next"]
            if td["done"].item():
                break
        assert td["success"].item()
        angles = {s: abs(float(a)) for s, a in env.base.handle_angles().items()}
        other = "right" if side == "left" else "left"
        assert angles[side] >= np.radians(60) and angles[other] < np.radians(5), angles
    env.close()


def test_left_is_the_robots_left_and_the_images_right(simulator):
    """Both handles are in view; the left one (world +y) lies on the image's right half."""
    env = ManiSkillEnv(ENV_ID, obs_mode="rgbd", action_mode="keyframe")
    for seed in range(3):
        td = env.reset(TensorDict({"seed": torch.tensor(seed)}, []))
        left, right = env.base.handle_position("left"), env.base.handle_position("right")
        assert left[1] > right[1]
        img = td["rgb"].permute(1, 2, 0).cpu().numpy().astype(np.float64)
        (ul, vl), (ur, vr) = _project(td, left), _project(td, right)
        assert ul > 64 > ur, (ul, ur)
        for u, v in ((ul, vl), (ur, vr)):
            window = img[v - 2 : v + 3, u - 2 : u + 3].reshape(-1, 3)
            dark_grey = (window.max(1) < 110) & (window.max(1) - window.min(1) < 15)
            assert dark_grey.sum() >= 5, "the handle's dark grey is visible where it is"
    env.close()


def test_turning_the_wrong_handle_fails(simulator):
    env = ManiSkillEnv(ENV_ID, obs_mode="state", action_mode="keyframe")
    env.reset(TensorDict({"seed": torch.tensor(0), "variation": torch.tensor(0)}, []))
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

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from imanip.envs import ManiSkillEnv
from imanip_envs.colors import COLORS
from imanip_envs.slide_block import TARGET_COLORS, TARGET_HALF

pytestmark = pytest.mark.sim

ENV_ID = "imanip/SlideBlock-v1"


# SAPIEN frees its render context with the last scene that used it, and rebuilding it costs
# ~10 s of shader compilation on the CPU renderer: one handle held for the whole process
# keeps every later rgbd environment's first frame fast.
_RENDER_CONTEXT = []


@pytest.fixture(scope="module")
def front_env(simulator):
    import sapien

    env = ManiSkillEnv(ENV_ID, obs_mode="rgbd", action_mode="keyframe")
    if not _RENDER_CONTEXT:
        _RENDER_CONTEXT.append(sapien.render.RenderSystem())
    yield env
    env.close()


def _pixel(td, point):
    """The mean colour of the 3x3 pixels around a world point's projection."""
    world2cam = np.linalg.inv(td["extrinsics"].numpy().astype(np.float64))
    cam = world2cam[:3, :3] @ np.asarray(point, dtype=np.float64) + world2cam[:3, 3]
    u, v, w = td["intrinsics"].numpy().astype(np.float64) @ cam
    col, row = int(round(u / w)), int(round(v / w))
    img = td["rgb"].numpy().astype(np.float64)
    assert 1 <= row < img.shape[1] - 1 and 1 <= col < img.shape[2] - 1, "point outside the image"
    return img[:, row - 1 : row + 2, col - 1 : col + 2].reshape(3, -1).mean(axis=1)


def _looks_like(rgb, name):
    """Channels that are off in the named colour render dark, channels fully on render bright."""
    for channel, value in zip(rgb, COLORS[name][:3]):
        if value == 0.0 and channel > 60:
            return False
        if value == 1.0 and channel < 200:
            return False
    return True


def test_all_four_targets_visible_in_their_colours(front_env):
    env = front_env
    layouts = []
    for seed in (0, 1):
        td = env.reset(TensorDict({"seed": torch.tensor(seed)}, []))
        for name, square in zip(TARGET_COLORS, env.base.targets):
            p = square.pose.p[0].numpy()
            assert _looks_like(_pixel(td, p), name), name
        layouts.append(np.stack([s.pose.p[0, :2].numpy() for s in env.base.targets]))
    assert not np.allclose(layouts[0], layouts[1], atol=0.02), "the layout is randomised"


def test_each_colour_slides_the_block_onto_its_own_target(simulator):
    env = ManiSkillEnv(ENV_ID, obs_mode="state", action_mode="keyframe")
    for v, name in enumerate(TARGET_COLORS):
        td = env.reset(TensorDict({"seed": torch.tensor(7), "variation": torch.tensor(v)}, []))
        assert td["instruction"] == f"slide the block to {name} target"
        start_z = env.base.block.pose.p[0, 2].item()
        for wp in env.base.expert():
            assert not wp.gripper_open, "the block is pushed with closed fingers, never grasped"
            td = env.step(td.set("action", torch.from_numpy(wp.as_action())))["next"]
        assert td["success"].item(), name
        block = env.base.block.pose.p[0].numpy()
        assert abs(block[2] - start_z) < 0.005, "the block slid, it was not lifted"
        for other, square in zip(TARGET_COLORS, env.base.targets):
            d = np.abs(block[:2] - square.pose.p[0, :2].numpy())
            assert np.all(d <= TARGET_HALF) == (other == name), other
    env.close()

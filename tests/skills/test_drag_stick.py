import numpy as np
import pytest
import torch
from tensordict import TensorDict

from imanip.envs import ManiSkillEnv
from imanip_envs.colors import COLOR_NAMES, COLORS
from imanip_envs.drag_stick import SQUARE_HALF

pytestmark = pytest.mark.sim

ENV_ID = "imanip/DragStick-v1"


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
        if 0.0 < value < 1.0 and not 60 < channel < 220:
            return False
    return True


def test_target_square_shows_the_variation_colour(front_env):
    env = front_env
    seen = []
    for v, name in enumerate(COLOR_NAMES):
        td = env.reset(TensorDict({"seed": torch.tensor(3), "variation": torch.tensor(v)}, []))
        assert td["instruction"] == f"use the stick to drag the cube onto the {name} target"
        assert env.base.distractor_color != name
        rgb = _pixel(td, env.base.target.pose.p[0].numpy())
        assert _looks_like(rgb, name), (name, rgb)
        assert _looks_like(_pixel(td, env.base.distractor.pose.p[0].numpy()), env.base.distractor_color)
        seen.append(rgb)
    seen = np.stack(seen)
    gaps = np.linalg.norm(seen[:, None] - seen[None], axis=-1) + np.eye(len(seen)) * 1e3
    assert gaps.min() > 20, "every colour renders distinguishably"


def test_cube_is_dragged_onto_the_target_not_the_distractor(simulator):
    env = ManiSkillEnv(ENV_ID, obs_mode="state", action_mode="keyframe")
    for seed, v in ((2, 0), (5, 19)):
        td = env.reset(TensorDict({"seed": torch.tensor(seed), "variation": torch.tensor(v)}, []))
        cube0 = env.base.cube.pose.p[0].numpy().copy()
        assert cube0[0] > 0.2, "the cube starts beyond the gripper's reach"
        for wp in env.base.expert():
            td = env.step(td.set("action", torch.from_numpy(wp.as_action())))["next"]
        assert td["success"].item()
        cube = env.base.cube.pose.p[0, :2].numpy()
        assert np.all(np.abs(cube - env.base.target.pose.p[0, :2].numpy()) <= SQUARE_HALF)
        assert not np.all(np.abs(cube - env.base.distractor.pose.p[0, :2].numpy()) <= SQUARE_HALF)
        assert env.base.agent.is_grasping(env.base.stick).item(), "the stick did the dragging"
    env.close()

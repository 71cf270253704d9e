import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from imanip.envs import ManiSkillEnv

pytestmark = pytest.mark.sim


@pytest.mark.parametrize(
    "obs_mode,action_mode", [("state", "control"), ("rgbd", "control"), ("rgbd", "keyframe"), ("state", "keyframe")]
)
def test_check_env_specs(simulator, obs_mode, action_mode):
    env = ManiSkillEnv("PickCube-v1", obs_mode=obs_mode, action_mode=action_mode, seed=0)
    try:
        check_env_specs(env, seed=0)
    finally:
        env.close()


def test_rgbd_observation_content(simulator):
    env = ManiSkillEnv("PickCube-v1", obs_mode="rgbd", points=True, seed=0)
    td = env.reset()
    assert td["rgb"].dtype == torch.uint8 and td["rgb"].shape == (3, 128, 128)
    assert td["depth"].dtype == torch.float32 and td["depth"].shape == (1, 128, 128)
    valid = td["depth"] > 0
    # Depth is metres: the table and robot are between 0.2 m and 2 m from the camera.
    assert 0.2 < td["depth"][valid].min() < td["depth"][valid].max() < 2.0
    assert td["rgb"].float().std() > 10  # an image, not a blank frame
    assert td["low_dim"].shape == (7,) and td["low_dim"][0] == 1.0 and td["low_dim"][-1] == 1.0
    assert td["instruction"] == "pick up the cube and move it to the goal"
    assert td["skill"] == "PickCube-v1" and td["variation"].item() == 0
    env.close()


def test_reset_is_deterministic_by_seed(simulator):
    env = ManiSkillEnv("PickCube-v1", obs_mode="state", action_mode="control")
    a = env.reset(TensorDict({"seed": torch.tensor(7)}, []))["state"]
    env.reset(TensorDict({"seed": torch.tensor(8)}, []))
    b = env.reset(TensorDict({"seed": torch.tensor(7)}, []))["state"]
    assert torch.equal(a, b)
    env.close()


def test_camera_resolution_is_configurable(simulator):
    from imanip.envs import CameraSpec

    env = ManiSkillEnv("PickCube-v1", camera=CameraSpec(width=64, height=48))
    td = env.reset()
    assert td["rgb"].shape == (3, 48, 64) and td["depth"].shape == (1, 48, 64)
    env.close()


def test_bad_action_shape_is_named(simulator):
    env = ManiSkillEnv("PickCube-v1", obs_mode="state")
    td = env.reset()
    with pytest.raises(ValueError, match="'action' must have shape"):
        env.step(td.set("action", torch.zeros(5)))
    bad = torch.tensor([float("nan"), 0, 0.3, 0, 1, 0, 0, 1, 0])
    with pytest.raises(ValueError, match="NaN or infinite"):  # stopped before the motion planner
        env.step(td.set("action", bad))
    env.close()


def test_unknown_task_is_named(simulator):
    with pytest.raises(ValueError, match="NoSuchTask-v0"):
        ManiSkillEnv("NoSuchTask-v0")

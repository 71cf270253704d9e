import numpy as np
import pytest
import torch

from imanip.envs import ManiSkillEnv

from skill_helpers import mean_colour, pixel, reset, rgbd_env_fixture, run_expert

pytestmark = pytest.mark.sim

ENV_ID = "imanip/CloseJar-v1"

rgbd_env = rgbd_env_fixture(ENV_ID)


def _target_jar_point(env):
    return env.base.target_jar.pose.p[0].cpu().numpy().astype(np.float64) + np.array([0.0, 0.0, 0.04])


def test_every_colour_renders_on_the_target_jar(rgbd_env):
    """Same seed, every variation: the jar at the target's place shows the named colour."""
    from imanip_envs.colors import COLOR_NAMES, COLORS

    env = rgbd_env
    patches = {}
    for v, name in enumerate(COLOR_NAMES):
        td = reset(env, 3, v)
        assert td["instruction"] == f"close the {name} jar"
        assert env.base.colors[env.base.target_index] == name
        assert env.base.colors[1 - env.base.target_index] != name
        patches[name] = mean_colour(td, _target_jar_point(env)) / 255.0
    # The renderer's response is monotonic but not linear: check what it must preserve. A
    # channel the colour lacks stays dark, a channel it has lights up, and brighter channels
    # of the colour render brighter.
    for name, patch in patches.items():
        rgb = np.asarray(COLORS[name][:3])
        assert np.all(patch[rgb == 0] < 0.05), (name, patch)
        assert np.all(patch[rgb > 0] > 0.15), (name, patch)
        for i in range(3):
            for j in range(3):
                if rgb[i] > rgb[j]:
                    assert patch[i] > patch[j] + 0.05, (name, patch)
                elif rgb[i] == rgb[j]:
                    assert abs(patch[i] - patch[j]) < 0.03, (name, patch)
    values = np.stack(list(patches.values()))
    d = np.linalg.norm(values[:, None] - values[None], axis=-1) + np.eye(len(values))
    assert d.min() > 0.05, "every colour looks different"


def test_jars_and_lid_are_visible_and_apart(rgbd_env):
    from imanip_envs.close_jar import MIN_SPACING

    env = rgbd_env
    for seed in range(3):
        td = reset(env, seed)
        points = [j.pose.p[0].cpu().numpy() for j in env.base.jars] + [env.base.lid.pose.p[0].cpu().numpy()]
        for p in points:
            u, v = pixel(td, p)
            assert 0 <= u < 128 and 0 <= v < 128
        xy = np.array([p[:2] for p in points])
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(3)
        assert d.min() >= MIN_SPACING - 1e-6
        assert not td["success"].item()


def test_expert_closes_the_named_jar_only(simulator):
    env = ManiSkillEnv(ENV_ID, obs_mode="state", action_mode="keyframe")
    for seed, v in [(7, 5), (8, 16)]:
        td, _ = run_expert(env, reset(env, seed, v))
        assert td["success"].item()
        lid = env.base.lid.pose.p[0].cpu().numpy()
        other = env.base.jars[1 - env.base.target_index].pose.p[0].cpu().numpy()
        assert np.linalg.norm(lid[:2] - other[:2]) > 0.1
    env.close()


def test_lid_on_the_wrong_jar_fails(simulator):
    """Seating the lid on the distractor is no success."""
    from mani_skill.utils.structs.pose import Pose

    from imanip_envs.close_jar import LID_SEATED_Z

    env = ManiSkillEnv(ENV_ID, obs_mode="state", action_mode="keyframe")
    reset(env, 2)
    base = env.base
    for index, expected in ((1 - base.target_index, False), (base.target_index, True)):
        jar = base.jars[index].pose.p[0].cpu().numpy()
        p = torch.tensor([[jar[0], jar[1], LID_SEATED_Z + 0.001]], dtype=torch.float32)
        base.lid.set_pose(Pose.create_from_pq(p, torch.tensor([[1.0, 0.0, 0.0, 0.0]])))
        assert bool(base.evaluate()["success"].item()) is expected
    env.close()

"""What the skill tests share: reading the front camera at world points, and running the expert."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from imanip.envs import ManiSkillEnv


def rgbd_env_fixture(env_id):
    """A module-scoped ``rgbd_env`` fixture: one rendering environment per test file.

    Rendering environments are slow to build, so a file's image tests share one. The render
    context itself is held by the session's ``simulator`` fixture.
    """

    @pytest.fixture(scope="module")
    def rgbd_env(simulator):
        env = ManiSkillEnv(env_id, obs_mode="rgbd", action_mode="keyframe")
        yield env
        env.close()

    return rgbd_env


def project(td, point):
    """Sub-pixel ``(u, v)`` of a world point in the front camera (``extrinsics`` is world-from-camera)."""
    world2cam = np.linalg.inv(td["extrinsics"].cpu().numpy().astype(np.float64))
    cam = world2cam[:3, :3] @ np.asarray(point, dtype=np.float64) + world2cam[:3, 3]
    u, v, w = td["intrinsics"].cpu().numpy().astype(np.float64) @ cam
    return np.array([u / w, v / w])


def pixel(td, point):
    """The integer ``(u, v)`` (column, row) of the pixel a world point lands on."""
    return np.round(project(td, point)).astype(int)


def window_fits(td, point, r=1):
    """Whether the ``(2r+1)``-pixel square around a world point's pixel lies inside the image."""
    u, v = pixel(td, point)
    _, height, width = td["rgb"].shape
    return bool(r <= v < height - r and r <= u < width - r)


def window(td, point, r=1):
    """The RGB values (0-255, one row per pixel) of the ``(2r+1)``-pixel square around a world point.

    Nothing is clipped or checked here: a test that needs the whole square asserts
    ``window_fits`` itself, so the check shows in the test.
    """
    u, v = pixel(td, point)
    img = td["rgb"].permute(1, 2, 0).cpu().numpy().astype(np.float64)
    return img[v - r : v + r + 1, u - r : u + r + 1].reshape(-1, 3)


def mean_colour(td, point, r=1):
    """The mean RGB (0-255) of the ``(2r+1)``-pixel square around a world point."""
    return window(td, point, r).mean(axis=0)


def looks_like(rgb, name, half_tones=True):
    """Channels off in the named colour render dark, channels fully on render bright.

    With ``half_tones``, channels at an intermediate level must also render in between.
    """
    from imanip_envs.colors import COLORS

    for channel, value in zip(rgb, COLORS[name][:3]):
        if value == 0.0 and channel > 60:
            return False
        if value == 1.0 and channel < 200:
            return False
        if half_tones and 0.0 < value < 1.0 and not 60 < channel < 220:
            return False
    return True


def reset(env, seed, variation=None):
    """Reset to a fixed seed and, if given, a fixed variation."""
    td = {"seed": torch.tensor(seed)}
    if variation is not None:
        td["variation"] = torch.tensor(variation)
    return env.reset(TensorDict(td, []))


def run_expert(env, td, stop_at_done=True):
    """Step the scripted expert's waypoints from ``td``; returns the last step's td and the waypoints run.

    The expert plans from the live state, so its waypoints are drawn while stepping. With
    ``stop_at_done=False`` every waypoint runs even past success, so the outcome is judged on
    the state the whole plan leaves behind.
    """
    waypoints = []
    for wp in env.base.expert():
        waypoints.append(wp)
        td = env.step(td.set("action", torch.from_numpy(wp.as_action())))["next"]
        if stop_at_done and td["done"].item():
            break
    return td, waypoints

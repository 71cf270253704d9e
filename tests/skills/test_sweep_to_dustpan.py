import numpy as np
import pytest
import torch
from tensordict import TensorDict

from imanip.envs import ManiSkillEnv
from imanip_envs.sweep_to_dustpan import MIN_INSIDE, N_DIRT, SIZES

pytestmark = pytest.mark.sim

ENV_ID = "imanip/SweepToDustpan-v1"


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


def _column(td, point):
    world2cam = np.linalg.inv(td["extrinsics"].numpy().astype(np.float64))
    cam = world2cam[:3, :3] @ np.asarray(point, dtype=np.float64) + world2cam[:3, 3]
    u, _, w = td["intrinsics"].numpy().astype(np.float64) @ cam
    return u / w


def _pan_pixels(td, base):
    """Per dustpan: its blue pixels' count and topmost image row (the pans are the only blue)."""
    r, g, b = td["rgb"].numpy().astype(np.int32)
    mask = (b > r + 40) & (b > g + 20)
    cols = {s: _column(td, base.pans[s].pose.p[0].numpy()) for s in SIZES}
    split = (cols["short"] + cols["tall"]) / 2
    side = np.arange(mask.shape[1])[None, :] < split
    out = {}
    for s in SIZES:
        mine = mask & (side if cols[s] < split else ~side)
        rows = np.nonzero(mine.any(axis=1))[0]
        out[s] = (int(mine.sum()), int(rows.min()) if len(rows) else mask.shape[0])
    return out


def test_tall_dustpan_stands_out_in_the_image(front_env):
    env = front_env
    sides = set()
    for seed in range(4):
        for v, size in enumerate(SIZES):
            td = env.reset(TensorDict({"seed": torch.tensor(seed), "variation": torch.tensor(v)}, []))
            assert td["instruction"] == f"sweep dirt to the {size} dustpan"
            assert env.base.pan is env.base.pans[size]
            pix = _pan_pixels(td, env.base)
            assert pix["tall"][0] > 1.3 * pix["short"][0] > 0, pix
            assert pix["tall"][1] < pix["short"][1] - 5, pix
            sides.add(bool(env.base.pans["tall"].pose.p[0, 1] > 0))
    assert sides == {True, False}, "either dustpan may stand on either side"


def test_dirt_goes_into_the_named_dustpan_only(simulator):
    env = ManiSkillEnv(ENV_ID, obs_mode="state", action_mode="keyframe")
    for v, size in enumerate(SIZES):
        td = env.reset(TensorDict({"seed": torch.tensor(11), "variation": torch.tensor(v)}, []))
        other = env.base.pans[SIZES[1 - v]]
        assert env.base.dirt_inside() == 0 and env.base.dirt_inside(other) == 0
        for wp in env.base.expert():
            td = env.step(td.set("action", torch.from_numpy(wp.as_action())))["next"]
        assert td["success"].item(), size
        assert MIN_INSIDE <= env.base.dirt_inside() <= N_DIRT
        assert env.base.dirt_inside(other) == 0
    env.close()

import numpy as np
import pytest

from imanip.envs import ManiSkillEnv
from imanip_envs.sweep_to_dustpan import MIN_INSIDE, N_DIRT, SIZES

from skill_helpers import project, reset, rgbd_env_fixture, run_expert

pytestmark = pytest.mark.sim

ENV_ID = "imanip/SweepToDustpan-v1"

rgbd_env = rgbd_env_fixture(ENV_ID)


def _pan_pixels(td, base):
    """Per dustpan: its blue pixels' count and topmost image row (the pans are the only blue)."""
    r, g, b = td["rgb"].numpy().astype(np.int32)
    mask = (b > r + 40) & (b > g + 20)
    cols = {s: project(td, base.pans[s].pose.p[0].numpy())[0] for s in SIZES}
    split = (cols["short"] + cols["tall"]) / 2
    side = np.arange(mask.shape[1])[None, :] < split
    out = {}
    for s in SIZES:
        mine = mask & (side if cols[s] < split else ~side)
        rows = np.nonzero(mine.any(axis=1))[0]
        out[s] = (int(mine.sum()), int(rows.min()) if len(rows) else mask.shape[0])
    return out


def test_tall_dustpan_stands_out_in_the_image(rgbd_env):
    env = rgbd_env
    sides = set()
    for seed in range(4):
        for v, size in enumerate(SIZES):
            td = reset(env, seed, v)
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
        td = reset(env, 11, v)
        other = env.base.pans[SIZES[1 - v]]
        assert env.base.dirt_inside() == 0 and env.base.dirt_inside(other) == 0
        td, _ = run_expert(env, td, stop_at_done=False)
        assert td["success"].item(), size
        assert MIN_INSIDE <= env.base.dirt_inside() <= N_DIRT
        assert env.base.dirt_inside(other) == 0
    env.close()

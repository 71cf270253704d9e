import numpy as np
import pytest
import torch
from tensordict import TensorDict

from imanip.envs import ManiSkillEnv
from imanip_envs.colors import COLOR_NAMES, COLORS
from imanip_envs.stack_blocks import HALF, SIZE, StackBlocksEnv
from imanip_envs.toy_blocks import place

# How the front camera renders a lit, upward-facing surface of base colour c (per channel).
TONE = ([0.0, 0.5, 0.75, 1.0], [0.035, 0.66, 0.795, 0.91])


def pixels_of(rgb: np.ndarray, name: str, tol: float = 0.05) -> int:
    want = np.interp(np.asarray(COLORS[name][:3]), *TONE)
    return int((np.abs(rgb - want).max(axis=-1) < tol).sum())


def test_variations_are_colour_times_count():
    variations = StackBlocksEnv.variations()
    assert len(variations) == 60
    assert {(v["color"], v["count"]) for v in variations} == {(c, n) for c in COLOR_NAMES for n in (2, 3, 4)}
    assert StackBlocksEnv.instruction_for(0) == "stack 2 red blocks"
    assert StackBlocksEnv.instruction_for(59) == "stack 4 white blocks"


@pytest.mark.sim
def test_target_and_distractor_colours_are_visible(simulator):
    env = ManiSkillEnv("imanip/StackBlocks-v1", obs_mode="rgbd", action_mode="keyframe")
    for v in (0, 13, 29, 44, 57):
        td = env.reset(TensorDict({"seed": torch.tensor(v), "variation": torch.tensor(v)}, []))
        rgb = td["rgb"].permute(1, 2, 0).numpy().astype(np.float64) / 255.0
        target, distractor = env.base.params["color"], env.base.distractor_color
        assert target != distractor
        # Four blocks' top faces each: a few pixels apiece at 128x128.
        assert pixels_of(rgb, target) >= 8, (v, target)
        assert pixels_of(rgb, distractor) >= 8, (v, distractor)
    env.close()


@pytest.mark.sim
def test_success_needs_count_target_blocks_stacked_on_the_area(simulator):
    env = ManiSkillEnv("imanip/StackBlocks-v1", obs_mode="state", action_mode="keyframe")
    base = env.base
    env.reset(TensorDict({"seed": torch.tensor(4), "variation": torch.tensor(1)}, []))  # 3 red blocks
    assert base.count == 3
    a = base.pose_of(base.area)[0]

    def stack(blocks, x=a[0], y=a[1]):
        for level, block in enumerate(blocks):
            place(block, x, y, HALF + level * SIZE, base.area_yaw)

    def success():
        return bool(base.evaluate()["success"].item())

    stack(base.targets[:2])
    assert base.stack_height() == 2 and not success()
    stack(base.targets[:3])
    assert base.stack_height() == 3 and success()
    # A distractor at the bottom: the target blocks no longer stand on the area.
    stack([base.distractors[0]] + base.targets[:3])
    assert not success()
    # A full stack beside the area does not count.
    stack(base.targets[:3], x=a[0] + 0.15)
    assert base.stack_height() == 0 and not success()
    env.close()

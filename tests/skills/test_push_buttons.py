import numpy as np
import pytest
import torch
from tensordict import TensorDict

from imanip.envs import ManiSkillEnv
from imanip_envs.colors import COLOR_NAMES, COLORS
from imanip_envs.push_buttons import PushButtonsEnv

# How the front camera renders a lit, upward-facing surface of base colour c (per channel).
TONE = ([0.0, 0.5, 0.75, 1.0], [0.035, 0.66, 0.795, 0.91])


def rendered_color(pixel) -> str:
    """The palette colour whose rendering is nearest to an RGB pixel in [0, 1]."""
    palette = {n: np.interp(np.asarray(COLORS[n][:3]), *TONE) for n in COLOR_NAMES}
    return min(palette, key=lambda n: float(np.linalg.norm(palette[n] - pixel)))


def project(td, point) -> tuple[int, int]:
    world2cam = np.linalg.inv(td["extrinsics"].numpy())
    c = world2cam[:3, :3] @ np.asarray(point) + world2cam[:3, 3]
    u, v, w = td["intrinsics"].numpy() @ c
    return int(u / w), int(v / w)


def test_variations_enumerate_counts_and_colours():
    variations = PushButtonsEnv.variations()
    assert len(variations) == 50
    counts = [v["count"] for v in variations]
    assert {c: counts.count(c) for c in (1, 2, 3)} == {1: 17, 2: 17, 3: 16}
    for v in variations:
        assert len(set(v["button_colors"])) == 3
    assert PushButtonsEnv.instruction_for(0) == "push the red button"
    assert PushButtonsEnv.instruction_for(2) == "push the lime button, then the silver button, then the azure button"
    assert PushButtonsEnv.instruction_for(1).count(", then the ") == 1


@pytest.mark.sim
def test_button_colours_are_visible(simulator):
    """Every cap shows its own colour in the front image, so the named buttons can be found."""
    env = ManiSkillEnv("imanip/PushButtons-v1", obs_mode="rgbd", action_mode="keyframe")
    for v in (0, 1, 2, 26, 49):
        td = env.reset(TensorDict({"seed": torch.tensor(v + 1), "variation": torch.tensor(v)}, []))
        rgb = td["rgb"].permute(1, 2, 0).numpy().astype(np.float64) / 255.0
        base = env.base
        seen = []
        for k, button in enumerate(base.buttons):
            p = base.pose_of(button)[0] + [0, 0, 0.045]
            u, w = project(td, p)
            seen.append(rendered_color(rgb[w, u]))
        assert seen == base.button_colors, (v, seen, base.button_colors)
        for name in PushButtonsEnv.sequence_of(base.params):
            assert name in td["instruction"] and name in seen
    env.close()


def _press(env, k):
    for wp in env.base.press(k):
        result = env.executor.move_to(wp.position, wp.quaternion, wp.gripper_open)
        assert result.reached, result.status


@pytest.mark.sim
def test_order_matters_and_presses_latch(simulator):
    env = ManiSkillEnv("imanip/PushButtons-v1", obs_mode="state", action_mode="keyframe")
    base = env.base
    env.reset(TensorDict({"seed": torch.tensor(3), "variation": torch.tensor(1)}, []))
    first, second = base.targets
    _press(env, second)  # the wrong one first
    _press(env, first)
    _press(env, second)
    assert base.pressed_order == [second, first]
    assert not base.evaluate()["success"].item()

    env.reset(TensorDict({"seed": torch.tensor(3), "variation": torch.tensor(1)}, []))
    assert base.pressed_order == []
    _press(env, first)
    assert not base.evaluate()["success"].item()
    # Lift off: the spring returns the cap, the press stays recorded.
    p, q = env.executor.tcp_pose()
    env.executor.move_to(p + [0, 0, 0.06], q, False)
    assert base.depressions()[first] < 0.002
    assert base.pressed_order == [first]
    _press(env, second)
    assert base.evaluate()["success"].item()
    env.close()

import pytest
import torch

from imanip.evaluation import evaluate_skills
from imanip.training.single import make_policy

pytestmark = pytest.mark.sim


def test_episodes_are_reproducible_and_workers_do_not_change_results(simulator):
    module = make_policy("cpu", seed=0)
    one = evaluate_skills(module, ["open_drawer"], episodes=2, max_keyframes=2, workers=1)
    two = evaluate_skills(module, ["open_drawer"], episodes=2, max_keyframes=2, workers=2)
    assert one["open_drawer"]["per_episode"] == two["open_drawer"]["per_episode"]
    assert one["open_drawer"]["keyframes_mean"] == two["open_drawer"]["keyframes_mean"]
    assert 0 <= one["open_drawer"]["success"] <= 1


def test_unknown_skill_is_named():
    with pytest.raises(KeyError, match="unknown skill 'fly'"):
        evaluate_skills(make_policy("cpu"), ["fly"], episodes=1)

import pytest
import torch

from imanip.evaluation import evaluate_skills
from imanip.training.single import make_policy

pytestmark = pytest.mark.sim


def test_episodes_are_reproducible_and_workers_do_not_change_results(simulator):
    module = make_policy("cpu", seed=0)
    # Workers compute with one thread each; bf16 sums depend on how a reduction is split over
    # threads, and an untrained policy's near-tied logits would turn that into another keyframe.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        # Screw motions only: RRT-Connect's random stream is process-wide and cannot be seeded.
        one = evaluate_skills(module, ["open_drawer"], episodes=2, max_keyframes=2, workers=1,
                              executor_kwargs=dict(planner="screw"))
    finally:
        torch.set_num_threads(threads)
    two = evaluate_skills(module, ["open_drawer"], episodes=2, max_keyframes=2, workers=2,
                          executor_kwargs=dict(planner="screw"))
    assert one["open_drawer"]["per_episode"] == two["open_drawer"]["per_episode"]
    assert one["open_drawer"]["keyframes_mean"] == two["open_drawer"]["keyframes_mean"]
    assert 0 <= one["open_drawer"]["success"] <= 1


def test_unknown_skill_is_named():
    with pytest.raises(KeyError, match="unknown skill 'fly'"):
        evaluate_skills(make_policy("cpu"), ["fly"], episodes=1)

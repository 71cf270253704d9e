"""The anchor plugin (L2-SP): a stage's trainable weights are pulled toward where it started."""

import pytest
import torch
from synthetic_data import synthetic_dataset

from imanip.continual import ContinualLearner, LearnerConfig, Scenario, preset
from imanip.continual.plugins import Anchor
from imanip.evaluation.offline import offline_evaluator
from imanip.objectives.anchor import AnchorPenalty
from imanip.training import TrainConfig


def test_the_penalty_is_zero_at_the_start_and_its_gradient_pulls_back():
    lin = torch.nn.Linear(3, 2)
    penalty = AnchorPenalty(lin.named_parameters(), weight=2.0)
    assert penalty(None)["loss_anchor"].item() == 0.0
    start = lin.weight.detach().clone()
    with torch.no_grad():
        lin.weight.add_(0.5)
    loss = penalty(None)["loss_anchor"]
    assert loss.item() == pytest.approx(0.5 * 2.0 * 6 * 0.25)
    loss.backward()
    # d/dtheta of weight/2 (theta - theta0)^2 = weight (theta - theta0)
    assert torch.allclose(lin.weight.grad, 2.0 * (lin.weight.detach() - start))
    assert penalty.distance() == pytest.approx((6 * 0.25) ** 0.5)
    with pytest.raises(ValueError, match="weight must be >= 0"):
        AnchorPenalty(lin.named_parameters(), weight=-1)
    with pytest.raises(ValueError, match="no parameters"):
        AnchorPenalty([], weight=1)


def test_options_are_checked():
    assert Anchor(anchor_groups="heads+decoder").anchor_groups == ("heads", "decoder")
    with pytest.raises(ValueError, match="parameter groups among"):
        Anchor(anchor_groups=("headz",))
    with pytest.raises(ValueError, match="anchor_weight must be >= 0"):
        Anchor(anchor_weight=-0.1)
    # a method option: on with its weight, off with 0
    assert [p.kind for p in preset("heads").configure(anchor_weight=3).plugins][-1] == "anchor"
    assert "anchor" not in [p.kind for p in preset("heads").configure(anchor_weight=3).configure(anchor_weight=0).plugins]


def _new_head_distance(tmp_path, weight):
    datasets = {f"s{i}": synthetic_dataset(n=8, seed=i, skill=f"s{i}") for i in range(2)}
    cfg = LearnerConfig(train=TrainConfig(steps=6, batch_size=2, warmup_steps=1, lr=1e-2, progress=False), stats_batch=4)
    method = preset("finetune").configure(skill_heads=True, freeze="encoder+perceiver", anchor_weight=weight)
    learner = ContinualLearner(Scenario.parse("B1-1N1", ["s0", "s1"]), method, datasets, offline_evaluator(datasets),
                               tmp_path, cfg, log=lambda *_: None)
    learner.run()
    policy = learner.module.policy
    # the new head started as a copy of the shared decoder, which this method freezes
    shared = dict(policy.decoder.named_parameters())
    return sum(((p - shared[n]) ** 2).sum().item() for n, p in policy.heads["s1"].named_parameters()) ** 0.5


def test_a_strong_pull_keeps_the_new_head_near_its_start(tmp_path):
    free = _new_head_distance(tmp_path / "free", 0)
    pulled = _new_head_distance(tmp_path / "pulled", 1e4)
    assert free > 0 and pulled < 0.5 * free

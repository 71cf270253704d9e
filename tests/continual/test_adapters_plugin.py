"""The adapters preset: old skills bit-identical over two stages, a stage trains only its new
skill's adapters, and a stopped stage resumes to the same weights."""

from dataclasses import dataclass

import torch
from stage_checks import SKILLS, Record, assert_old_skills_exact, batch_of, outputs, resumed_and_uninterrupted
from synthetic_data import synthetic_dataset

from imanip.continual import ContinualLearner, LearnerConfig, Scenario, preset
from imanip.continual.methods import Method
from imanip.continual.plugins import Plugin
from imanip.evaluation.offline import offline_evaluator
from imanip.training import TrainConfig


def _datasets(skills=SKILLS):
    return {s: synthetic_dataset(n=8, seed=i, skill=s) for i, s in enumerate(skills)}


@dataclass
class _ActFirst(Plugin):
    """Acts on the new skill's batch after growth and before training (as a stage's probe does),
    so that a merge kept from then would be served stale afterwards."""

    kind = "act_first"

    def training_skills(self, ctx, skills):
        if ctx.stage.index > 0:
            outputs(ctx.module, ctx.datasets, tuple(ctx.stage.new))
        return skills


def test_old_skills_stay_bit_identical_and_each_stage_trains_its_adapters_alone(tmp_path):
    datasets = _datasets()
    cfg = LearnerConfig(train=TrainConfig(steps=4, batch_size=4, lr=1e-2, warmup_steps=1, progress=False), stats_batch=4)
    method = preset("adapters").configure(adapter_rank=2)
    learner = ContinualLearner(Scenario.parse("B1-2N1", list(SKILLS)),
                               Method("adapters", method.plugins + (_ActFirst(), Record())),
                               datasets, offline_evaluator(datasets), tmp_path, cfg, log=lambda *_: None)
    doc = learner.run()
    policy = learner.module.policy
    assert policy.adapter_skills == ["s1", "s2"] and not policy.heads
    trainable = doc["stages"][2]["trainable_params"]
    assert trainable == sum(p.numel() for _, p in policy.parameter_groups()["adapters"])
    assert trainable <= 0.2 * doc["stages"][2]["total_params"]
    assert_old_skills_exact(next(p for p in learner.plugins if isinstance(p, Record)).seen)
    # acting on one skill's batch runs its merged weights: they hold what the stage trained
    # (the optimiser's in-place updates included), as the unmerged sum does
    td = batch_of(learner.module, datasets, ("s2",))
    learner.module.eval()
    with torch.no_grad():
        merged = learner.module(td.clone())[("q", "trans")]
    summed = learner.module(td.clone())[("q", "trans")].detach()
    torch.testing.assert_close(merged, summed, rtol=1e-4, atol=1e-4)


def test_a_stopped_adapter_stage_resumes_to_the_same_weights(tmp_path):
    datasets = _datasets(SKILLS[:2])
    cfg = LearnerConfig(train=TrainConfig(steps=3, batch_size=2, warmup_steps=1, checkpoint_every=1, progress=False),
                        stats_batch=4)

    def learner(out):
        return ContinualLearner(Scenario.parse("B1-1N1", list(SKILLS[:2])), preset("adapters").configure(adapter_rank=2),
                                datasets, offline_evaluator(datasets), out, cfg, log=lambda *_: None)

    a, b = resumed_and_uninterrupted(learner, tmp_path)
    assert set(a) == set(b) and any(".adapters.s1." in k for k in a)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_the_adapters_learn_at_their_multiple_of_the_stage_rate(tmp_path):
    """adapter_lr_scale=2 at lr x trains the adapters as lr 2x does (every trainable parameter of
    an adapter stage is an adapter); the optimiser holds the scaled rate in a group of its own."""
    datasets = _datasets(SKILLS[:2])

    def run(out, lr, scale):
        # the base stage trains nothing, so the stage of adapters is all that differs
        cfg = LearnerConfig(train=TrainConfig(steps=3, batch_size=2, lr=lr, warmup_steps=1, progress=False),
                            stats_batch=4, base_steps=0)
        learner = ContinualLearner(Scenario.parse("B1-1N1", list(SKILLS[:2])),
                                   preset("adapters").configure(adapter_rank=2, adapter_lr_scale=scale),
                                   datasets, offline_evaluator(datasets), out, cfg, log=lambda *_: None)
        learner.run()
        return {k: v.clone() for k, v in learner.module.policy.state_dict().items()}

    scaled, plain = run(tmp_path / "scaled", 1e-3, 2.0), run(tmp_path / "plain", 2e-3, 1.0)
    assert all(torch.equal(scaled[k], plain[k]) for k in scaled)
    one = run(tmp_path / "one", 1e-3, 1.0)
    assert not all(torch.equal(scaled[k], one[k]) for k in scaled)


def test_the_trainer_puts_each_scaled_group_in_its_own_optimiser_group_and_refuses_unknown_ones():
    import pytest

    from imanip.models.factory import make_policy
    from imanip.objectives.action_loss import KeyframeActionLoss
    from imanip.training import KeyframeBatches, StageTrainer

    module = make_policy("cpu", seed=0)
    module.policy.freeze(["encoder"])
    cfg = TrainConfig(steps=1, batch_size=2, lr=1e-3, progress=False)
    source = KeyframeBatches.from_datasets([synthetic_dataset()], seed=0)
    t = StageTrainer(module, [KeyframeActionLoss(module)], source, cfg, lr_scales={"decoder": 4.0})
    decoder = {id(p) for _, p in module.policy.parameter_groups()["decoder"] if p.requires_grad}
    groups = {g["initial_lr"]: {id(p) for p in g["params"]} for g in t.optimizer.param_groups}  # before warm-up
    assert groups[4e-3] == decoder and groups[1e-3] and not groups[1e-3] & decoder
    with pytest.raises(ValueError, match="lr_scales names unknown groups"):
        StageTrainer(module, [KeyframeActionLoss(module)], source, cfg, lr_scales={"decodr": 2.0})

"""The heads plugin: a new skill trains its own decoder; the old skill's outputs stay as they were."""

from dataclasses import dataclass

import torch
from stage_checks import resumed_and_uninterrupted
from synthetic_data import synthetic_dataset

from imanip.continual import ContinualLearner, LearnerConfig, Scenario, preset
from imanip.continual.methods import Method
from imanip.continual.plugins import Plugin
from imanip.data.batches import to_policy_batch
from imanip.evaluation.offline import offline_evaluator
from imanip.training import TrainConfig

KEYS = (("q", "trans"), ("q", "rot"), ("q", "grip"))


def _outputs(module, ds):
    rows = ds.data[:4]
    cfg = module.policy.config
    td = to_policy_batch(rows, cfg.scene_bounds, cfg.voxel_size, ds.instructions_for(rows.get("episode")))
    was = module.training
    module.eval()
    with torch.no_grad():
        out = module(td)
    module.train(was)
    return {k: out[k].clone() for k in KEYS}


@dataclass
class _Record(Plugin):
    """Outputs on both skills when stage 1 starts (after growth) and when it ends."""

    kind = "record"

    def start(self, config):
        self.seen = {}

    def training_skills(self, ctx, skills):
        if ctx.stage.index == 1:
            self.seen["start"] = {s: _outputs(ctx.module, ctx.datasets[s]) for s in ("s0", "s1")}
        return skills

    def after_training(self, ctx):
        if ctx.stage.index == 1:
            self.seen["end"] = {s: _outputs(ctx.module, ctx.datasets[s]) for s in ("s0", "s1")}


def test_old_skill_is_bit_identical_when_only_its_new_head_trains(tmp_path):
    datasets = {f"s{i}": synthetic_dataset(n=8, seed=i, skill=f"s{i}") for i in range(2)}
    cfg = LearnerConfig(train=TrainConfig(steps=3, batch_size=2, warmup_steps=1, progress=False), stats_batch=4)
    base = preset("finetune").configure(skill_heads=True, freeze="encoder+perceiver")
    learner = ContinualLearner(Scenario.parse("B1-1N1", ["s0", "s1"]), Method("heads", base.plugins + (_Record(),)),
                               datasets, offline_evaluator(datasets), tmp_path, cfg, log=lambda *_: None)
    doc = learner.run()
    policy = learner.module.policy
    assert sorted(policy.heads) == ["s1"] and policy.route(["do the s1 task", "do the s0 task"]) == ["s1", ""]
    assert doc["stages"][1]["trainable_params"] == sum(p.numel() for _, p in policy.parameter_groups()["heads"])
    seen = next(p for p in learner.plugins if isinstance(p, _Record)).seen
    assert all(torch.equal(seen["start"]["s0"][k], seen["end"]["s0"][k]) for k in KEYS)
    assert not torch.equal(seen["start"]["s1"][("q", "trans")], seen["end"]["s1"][("q", "trans")])


def test_a_stopped_stage_resumes_to_the_same_heads(tmp_path):
    datasets = {f"s{i}": synthetic_dataset(n=8, seed=i, skill=f"s{i}") for i in range(2)}
    cfg = LearnerConfig(train=TrainConfig(steps=3, batch_size=2, warmup_steps=1, checkpoint_every=1, progress=False),
                        stats_batch=4)

    def learner(out):
        return ContinualLearner(Scenario.parse("B1-1N1", ["s0", "s1"]), preset("imanip_heads").configure(per_keyframe=1),
                                datasets, offline_evaluator(datasets), out, cfg, log=lambda *_: None)

    a, b = resumed_and_uninterrupted(learner, tmp_path)
    assert set(a) == set(b) and any(k.startswith("heads.s1.") for k in a)
    assert all(torch.equal(a[k], b[k]) for k in a)

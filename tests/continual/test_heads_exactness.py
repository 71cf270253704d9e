"""Every shipped preset that gives a skill its own parts leaves the old skills' outputs
bit-identical, over two incremental stages, while the new skills' outputs move."""

import pytest
import torch
from stage_checks import KEYS, SKILLS, Record, assert_old_skills_exact, outputs
from synthetic_data import synthetic_dataset

from imanip.continual import ContinualLearner, LearnerConfig, Scenario, preset
from imanip.continual.methods import Method
from imanip.evaluation.offline import offline_evaluator
from imanip.training import TrainConfig

@pytest.mark.parametrize("name", ["heads", "imanip_heads", "heads_contrast"])
def test_old_skills_stay_bit_identical_under_every_heads_preset(tmp_path, name):
    datasets = {s: synthetic_dataset(n=8, seed=i, skill=s) for i, s in enumerate(SKILLS)}
    cfg = LearnerConfig(train=TrainConfig(steps=4, batch_size=4, lr=1e-2, warmup_steps=1, progress=False), stats_batch=4)
    method = preset(name)
    if name == "imanip_heads":
        method = method.configure(per_keyframe=1)
    learner = ContinualLearner(Scenario.parse("B1-2N1", list(SKILLS)), Method(name, method.plugins + (Record(),)),
                               datasets, offline_evaluator(datasets), tmp_path, cfg, log=lambda *_: None)
    learner.run()
    policy = learner.module.policy
    # the stages' growth really is there and really learned: prompts, their gates, the columns
    assert sorted(policy.heads) == ["s1", "s2"] and policy.perceiver.owned_prompts == {"s1", "s2"}
    assert [o for o in policy.perceiver.extension_owners] == [("s1",), ("s2",)]
    assert all(policy.perceiver.prompt_gates[s].item() != 0 for s in ("s1", "s2"))
    assert all(b.attn.to_k.extensions[j].abs().sum() > 0 for b in policy.perceiver.blocks for j in (0, 1))
    assert_old_skills_exact(next(p for p in learner.plugins if isinstance(p, Record)).seen)


def test_shared_growth_moves_the_old_skills_which_is_why_heads_own_it(tmp_path):
    """The control: with ``own_growth=false`` (every row reads the new prompt and columns,
    as the paper's Extendable PerceiverIO has it) the old skill's outputs move."""
    datasets = {s: synthetic_dataset(n=8, seed=i, skill=s) for i, s in enumerate(SKILLS[:2])}
    cfg = LearnerConfig(train=TrainConfig(steps=4, batch_size=4, lr=1e-2, warmup_steps=1, progress=False), stats_batch=4)
    method = preset("heads").configure(own_growth=False)
    learner = ContinualLearner(Scenario.parse("B1-1N1", list(SKILLS[:2])),
                               Method("heads", method.plugins + (Record(mixed=SKILLS[:2]),)),
                               datasets, offline_evaluator(datasets), tmp_path, cfg, log=lambda *_: None)
    learner.run()
    seen = next(p for p in learner.plugins if isinstance(p, Record)).seen
    assert not learner.module.policy.perceiver.owned_prompts
    assert not torch.equal(seen[0]["s0"][("q", "trans")], seen[1]["s0"][("q", "trans")])


def test_owned_growth_replays_from_the_growth_log(tmp_path):
    datasets = {s: synthetic_dataset(n=8, seed=i, skill=s) for i, s in enumerate(SKILLS[:2])}
    cfg = LearnerConfig(train=TrainConfig(steps=2, batch_size=4, warmup_steps=1, progress=False), stats_batch=4)
    learner = ContinualLearner(Scenario.parse("B1-1N1", list(SKILLS[:2])), preset("heads"), datasets,
                               offline_evaluator(datasets), tmp_path, cfg, log=lambda *_: None)
    learner.run()
    from imanip.models.factory import load_policy

    loaded, _ = load_policy(tmp_path / "policies" / "stage_1.pt")
    assert loaded.policy.perceiver.owned_prompts == {"s1"} and loaded.policy.perceiver.extension_owners == [("s1",)]
    a = outputs(learner.module, datasets, SKILLS[:2])
    b = outputs(loaded, datasets, SKILLS[:2])
    assert all(torch.equal(a[k], b[k]) for k in KEYS)


def test_a_head_that_claims_a_base_skills_instruction_is_refused():
    from model_helpers import tiny_config

    from imanip.models import VoxelPolicy

    policy = VoxelPolicy(tiny_config())
    with pytest.raises(ValueError, match="'put it away'.*'s1'.*also one of 's0'"):
        policy.add_heads({"s1": ["do s1", "put it away"]}, others={"s0": ["put it away"]})


def test_owning_checks_what_it_owns():
    from model_helpers import tiny_config

    from imanip.models import VoxelPolicy

    policy = VoxelPolicy(tiny_config())
    policy.add_prompts(["s1"])
    policy.extend(8)
    with pytest.raises(ValueError, match="have no heads"):
        policy.own_growth(["s1"], ["s1"], [0])
    policy.add_heads({"s1": ["do s1"]})
    with pytest.raises(ValueError, match="extension block 3 does not exist"):
        policy.own_growth(["s1"], ["s1"], [3])
    policy.own_growth(["s1"], ["s1"], [0])
    with pytest.raises(ValueError, match="owned already"):
        policy.own_growth(["s1"], [], [0])


@pytest.mark.parametrize("name", ["heads", "heads_contrast"])
def test_owning_its_growth_leaves_the_new_skills_learning_bit_identical(tmp_path, name):
    """Without replay every training row is the new skill's, and a row that owns the stage's
    prompt and columns computes what every row computed when they were shared: the stage
    trains to the same weights, so the new skill loses nothing to the old skills' exactness."""
    datasets = {s: synthetic_dataset(n=8, seed=i, skill=s) for i, s in enumerate(SKILLS[:2])}
    cfg = LearnerConfig(train=TrainConfig(steps=4, batch_size=4, lr=1e-2, warmup_steps=1, progress=False), stats_batch=4)
    runs = {}
    for own in (True, False):
        learner = ContinualLearner(Scenario.parse("B1-1N1", list(SKILLS[:2])), preset(name).configure(own_growth=own),
                                   datasets, offline_evaluator(datasets), tmp_path / str(own), cfg, log=lambda *_: None)
        learner.run()
        runs[own] = learner.module
    a, b = runs[True].policy.state_dict(), runs[False].policy.state_dict()
    assert set(a) == set(b)
    assert all(torch.equal(a[k], b[k]) for k in a), [k for k in a if not torch.equal(a[k], b[k])][:5]
    new_a, new_b = outputs(runs[True], datasets, ("s1",)), outputs(runs[False], datasets, ("s1",))
    assert all(torch.equal(new_a[k], new_b[k]) for k in KEYS)
    old_a, old_b = outputs(runs[True], datasets, ("s0",)), outputs(runs[False], datasets, ("s0",))
    assert not torch.equal(old_a[("q", "trans")], old_b[("q", "trans")]), "shared growth moves s0; owned does not"

"""The evaluator and batch-source contracts: declared, conformed to, checked up front."""

import pytest

from imanip.data.batches import BatchSource, KeyframeBatches, MixedBatches
from imanip.data.memory import ReplayMemory
from imanip.evaluation.evaluator import CONTEXT, Evaluator, as_evaluator
from imanip.evaluation.offline import offline_evaluator
from synthetic_data import synthetic_dataset


def test_a_plain_evaluator_is_adapted_and_a_full_one_kept():
    seen = {}

    def plain(module, skills):
        seen["plain"] = (module, list(skills))
        return {s: 1.0 for s in skills}

    def filming(module, skills, stage=None, out=None):
        seen["filming"] = (stage, out)
        return {s: 0.5 for s in skills}

    def full(module, skills, stage=None, out=None, logger=None):
        return {}

    context = dict(stage=2, out="RUN", logger=None)
    assert as_evaluator(plain)("m", ["a"], **context) == {"a": 1.0} and seen["plain"] == ("m", ["a"])
    assert as_evaluator(filming)("m", ["a"], **context) == {"a": 0.5} and seen["filming"] == (2, "RUN")
    assert as_evaluator(full) is full
    assert isinstance(offline_evaluator({}), Evaluator) and set(CONTEXT) == {"stage", "out", "logger"}


def test_an_evaluator_of_the_wrong_shape_is_refused_before_training():
    with pytest.raises(TypeError, match=r"expected \(module, skills\)"):
        as_evaluator(lambda module: {})
    with pytest.raises(TypeError, match="expected a callable"):
        as_evaluator({"a": 1.0})


def test_the_library_batch_sources_conform_and_a_partial_one_is_named():
    from imanip.models import PolicyConfig, VoxelPolicy, VoxelPolicyModule
    from imanip.objectives import KeyframeActionLoss
    from imanip.training import TrainConfig
    from imanip.training.trainer import StageTrainer

    data = KeyframeBatches.from_datasets([synthetic_dataset(n=4, seed=0)], seed=0)
    mixed = MixedBatches([data, ReplayMemory(16)], [1.0, 0.0])
    assert all(isinstance(s, BatchSource) for s in (data, mixed, ReplayMemory(16)))
    assert len(mixed) == len(data) > 0

    class OnlySample:
        def sample(self, n):
            return data.sample(n)

    module = VoxelPolicyModule(VoxelPolicy(PolicyConfig.cpu()))
    cfg = TrainConfig(steps=1, batch_size=2, progress=False)
    with pytest.raises(TypeError, match=r"OnlySample lacks \['__len__', 'state_dict', 'load_state_dict', 'reseed'\]"):
        StageTrainer(module, [KeyframeActionLoss(module)], OnlySample(), cfg)
    with pytest.raises(ValueError, match="ReplayMemory holds no rows"):
        StageTrainer(module, [KeyframeActionLoss(module)], ReplayMemory(16), cfg)

"""One stage assembly: the source, the losses in order, the transforms the config asks for."""

import pytest
from imanip.data.batches import KeyframeBatches
from imanip.models.factory import make_policy
from imanip.objectives import KeyframeActionLoss
from imanip.training.stage import build_stage
from imanip.training.trainer import TrainConfig
from imanip.transforms import SE3Augmentation
from synthetic_data import synthetic_dataset


def test_the_stage_wraps_its_source_before_the_extra_losses_and_leads_with_the_action_loss():
    module = make_policy("cpu", seed=0)
    cfg = TrainConfig(steps=1, batch_size=2, trans_sigma=1.0, augment=True, progress=False, seed=3)
    order = []

    def wrap(source):
        order.append("wrap")
        assert isinstance(source, KeyframeBatches)
        return source

    def extra():
        order.append("losses")
        return []

    trainer = build_stage(module, [synthetic_dataset()], cfg, wrap_source=wrap, extra_losses=extra, tag="t")
    assert order == ["wrap", "losses"]
    assert isinstance(trainer.losses[0], KeyframeActionLoss) and trainer.losses[0].trans_sigma == 1.0
    assert [type(t) for t in trainer.transforms] == [SE3Augmentation]
    assert trainer.tag == "t"
    same = KeyframeBatches.from_datasets([synthetic_dataset()], seed=3)
    a, b = trainer.sampler.sample(4), same.sample(4)
    assert a.get("episode").tolist() == b.get("episode").tolist() and a.get("keyframe_idx").tolist() == b.get("keyframe_idx").tolist()


def test_a_stage_without_data_is_refused_by_name():
    with pytest.raises(ValueError, match="build_stage: no datasets"):
        build_stage(make_policy("cpu", seed=0), [], TrainConfig())

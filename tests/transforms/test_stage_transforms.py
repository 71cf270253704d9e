"""The stage applies its batch transforms as a list, in order, and checkpoints each one's stream."""

import pytest
import torch
from imanip.objectives.action_loss import KeyframeActionLoss
from imanip.training import KeyframeBatches, StageTrainer, TrainConfig
from imanip.models.factory import make_policy
from imanip.transforms import GeneratorState, MirrorAugmentation, SE3Augmentation, transforms_for
from synthetic_data import synthetic_dataset


class Jitter(GeneratorState):
    """A toy transform written outside the library: noise on the points from its own stream."""

    state_key = "jitter"

    def __init__(self, seed=0, log=None):
        self.generator = torch.Generator().manual_seed(seed)
        self.log = log if log is not None else []

    def __call__(self, td):
        points = td.get(("obs", "points"))
        noise = torch.randn(points.shape, generator=self.generator) * 1e-3
        self.log.append(float(noise.abs().sum()))
        out = td.copy()
        out.set(("obs", "points"), points + noise.to(points.dtype))
        return out


def _trainer(tmp_path, name, transforms=None, steps=4, **cfg):
    module = make_policy("cpu", seed=0)
    config = TrainConfig(steps=steps, batch_size=2, checkpoint_every=1, warmup_steps=1, progress=False, **cfg)
    return StageTrainer(module, [KeyframeActionLoss(module)], KeyframeBatches.from_datasets([synthetic_dataset()], seed=0),
                        config, checkpoint=tmp_path / name, transforms=transforms)


def test_the_config_asks_for_mirror_then_se3_each_on_its_own_stream():
    cfg = TrainConfig(augment=True, mirror=0.5, seed=3)
    made = transforms_for(cfg, (-0.5, -0.5, 0.0, 0.5, 0.5, 1.0), 16, proprio_dim=10, seed=3)
    assert [type(t) for t in made] == [MirrorAugmentation, SE3Augmentation]
    # the streams of the trainer before the transforms owned them (+3 mirror, +1 SE(3))
    assert torch.equal(made[0].generator.get_state(), torch.Generator().manual_seed(6).get_state())
    assert torch.equal(made[1].generator.get_state(), torch.Generator().manual_seed(4).get_state())
    assert made[1].low_dim_position == cfg.low_dim_position
    short = transforms_for(cfg, (-0.5, -0.5, 0.0, 0.5, 0.5, 1.0), 16, proprio_dim=4, seed=3)
    assert short[1].low_dim_position is None  # a 4-value low_dim has no hand position to move
    assert transforms_for(TrainConfig(augment=False), (0, 0, 0, 1, 1, 1), 16, proprio_dim=10, seed=0) == []


def test_a_transform_of_ones_own_runs_every_step_and_resumes_its_stream_exactly(tmp_path):
    full_log, part_log, resumed_log = [], [], []
    full = _trainer(tmp_path, "full.pt", [Jitter(5, full_log)], augment=False)
    full.fit(resume=False)
    assert len(full_log) == 4
    part = _trainer(tmp_path, "part.pt", [Jitter(5, part_log)], augment=False)
    part.fit(resume=False, stop_after=2)
    resumed = _trainer(tmp_path, "part.pt", [Jitter(5, resumed_log)], augment=False)
    assert resumed.try_resume()
    resumed.fit(resume=False)
    assert part_log + resumed_log == full_log  # the resumed draws continue the stream
    a, b = full.module.policy.state_dict(), resumed.module.policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_transforms_that_break_the_contract_are_refused_by_name(tmp_path):
    with pytest.raises(TypeError, match=r"batch transform function lacks \['state_dict', 'load_state_dict', 'state_key'\]"):
        _trainer(tmp_path, "x.pt", [lambda td: td])
    with pytest.raises(ValueError, match=r"share the state key\(s\) \['jitter'\]"):
        _trainer(tmp_path, "x.pt", [Jitter(0), Jitter(1)])


def test_a_checkpoint_from_before_the_transform_list_restores_its_streams(tmp_path):
    trainer = _trainer(tmp_path, "old.pt", augment=True, mirror=0.5)
    drawn = torch.Generator().manual_seed(123)
    torch.rand(7, generator=drawn)
    state = trainer.state_dict()
    del state["transforms"]
    state["aug_generator"], state["mirror_generator"] = drawn.get_state(), drawn.get_state()
    again = _trainer(tmp_path, "new.pt", augment=True, mirror=0.5)
    again.load_state_dict(state)
    assert all(torch.equal(t.generator.get_state(), drawn.get_state()) for t in again.transforms)

"""The moving average of the weights: its arithmetic, its checkpoint, the stage ending on it."""

import pytest
import torch
from imanip.objectives.action_loss import KeyframeActionLoss
from imanip.training import KeyframeBatches, StageTrainer, TrainConfig
from imanip.training.averaging import WeightAverage
from imanip.models.factory import make_policy
from synthetic_data import synthetic_dataset


def test_average_follows_the_warmed_up_decay_and_restores_the_raw_weights():
    p = torch.nn.Parameter(torch.zeros(3))
    avg = WeightAverage([p], decay=0.9)
    expected = torch.zeros(3)
    for step in range(1, 100):
        with torch.no_grad():
            p.fill_(float(step))
        d = min(0.9, (1 + avg.updates) / (10 + avg.updates))
        expected = d * expected + (1 - d) * float(step)
        avg.update()
    assert torch.allclose(avg.shadow[0], expected)
    assert avg.current_decay() == 0.9  # warmed up
    with avg.applied():
        assert torch.allclose(p.detach(), expected)
    assert torch.equal(p.detach(), torch.full((3,), 99.0))  # the raw weights are back


def test_average_state_round_trip_and_mismatch_named():
    a, b = torch.nn.Parameter(torch.randn(2, 2)), torch.nn.Parameter(torch.randn(4))
    avg = WeightAverage([a, b], 0.99)
    avg.update()
    again = WeightAverage([a, b], 0.99)
    again.load_state_dict(avg.state_dict())
    assert again.updates == 1 and all(torch.equal(x, y) for x, y in zip(avg.shadow, again.shadow))
    with pytest.raises(ValueError, match="averages 2 parameters, this run trains 1"):
        WeightAverage([a], 0.99).load_state_dict(avg.state_dict())
    with pytest.raises(ValueError, match=r"parameter 0 is \(4,\) here, \(2, 2\) in the checkpoint"):
        WeightAverage([b, a], 0.99).load_state_dict(avg.state_dict())
    for decay in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match="decay must lie in"):
            WeightAverage([a], decay)
    with pytest.raises(ValueError, match="ema_decay"):
        TrainConfig(ema_decay=1.0)
    with pytest.raises(ValueError, match="mirror is a probability"):
        TrainConfig(mirror=2.0)


def _trainer(tmp_path, name, steps=6):
    torch.manual_seed(0)
    module = make_policy("cpu", seed=0)
    # with the mirror augmentation too: its draws are part of the resumable state
    cfg = TrainConfig(steps=steps, batch_size=2, checkpoint_every=2, warmup_steps=2, progress=False, ema_decay=0.5,
                      mirror=0.5)
    return StageTrainer(module, [KeyframeActionLoss(module)],
                        KeyframeBatches.from_datasets([synthetic_dataset()], seed=0), cfg, checkpoint=tmp_path / name)


@pytest.mark.slow
def test_stage_ends_on_the_average_and_resumes_it_and_the_mirror_draws_exactly(tmp_path):
    full = _trainer(tmp_path, "full.pt")
    full.fit(resume=False)
    params = [p.detach() for p in full.params]
    assert all(torch.equal(p, s) for p, s in zip(params, full.average.shadow))
    part = _trainer(tmp_path, "part.pt")
    part.fit(resume=False, stop_after=3)
    raw = [p.detach().clone() for p in part.params]
    assert not all(torch.equal(p, s) for p, s in zip(raw, part.average.shadow))  # mid-stage: still raw
    resumed = _trainer(tmp_path, "part.pt")
    assert resumed.try_resume() and resumed.average.updates == 3
    resumed.fit(resume=False)
    a, b = full.module.policy.state_dict(), resumed.module.policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a), "the resumed average diverged"

"""The trainer's one hook route: callbacks at every point of a step, their state resumed."""

import pytest
import torch

from imanip.models.factory import make_policy
from imanip.objectives.action_loss import KeyframeActionLoss
from imanip.training import KeyframeBatches, StageTrainer, TrainConfig, TrainerCallback
from synthetic_data import synthetic_dataset


class Tally(TrainerCallback):
    state_key = "tally"

    def __init__(self):
        self.calls, self.grad_seen = [], []

    def before_backward(self, trainer, step):
        self.calls.append(("before_backward", step))

    def after_backward(self, trainer, step):
        self.calls.append(("after_backward", step))
        self.grad_seen.append(any(p.grad is not None and bool(p.grad.abs().sum()) for p in trainer.params))

    def after_update(self, trainer, step):
        self.calls.append(("after_update", step))

    def after_step(self, trainer, step, scalars):
        self.calls.append(("after_step", step))
        assert "loss" in scalars and trainer.step == step

    def state_dict(self):
        return {"calls": [list(c) for c in self.calls]}

    def load_state_dict(self, state):
        self.calls = [tuple(c) for c in (state or {}).get("calls", [])]


class OnlyAfterStep(TrainerCallback):
    def __init__(self):
        self.steps = []

    def after_step(self, trainer, step, scalars):
        self.steps.append(step)


def trainer(tmp_path, callbacks, steps=4):
    torch.manual_seed(0)
    module = make_policy("cpu", seed=0)
    cfg = TrainConfig(steps=steps, batch_size=2, checkpoint_every=1, warmup_steps=1, progress=False)
    return StageTrainer(module, [KeyframeActionLoss(module)], KeyframeBatches.from_datasets([synthetic_dataset()], seed=0),
                        cfg, checkpoint=tmp_path / "trainer.pt", callbacks=callbacks)


def test_every_point_is_called_in_order_and_the_state_resumes(tmp_path):
    tally, only = Tally(), OnlyAfterStep()
    t = trainer(tmp_path, [tally, only])
    assert t.callbacks.at["before_backward"] == [tally]  # a callback that skips a point costs nothing there
    t.fit(resume=False, stop_after=2)
    order = ["before_backward", "after_backward", "after_update", "after_step"]
    assert tally.calls == [(p, s) for s in (1, 2) for p in order] and only.steps == [1, 2]
    assert all(tally.grad_seen)  # after_backward sees the step's gradients
    again = Tally()
    resumed = trainer(tmp_path, [again])
    assert resumed.try_resume() and resumed.step == 2 and again.calls == tally.calls
    resumed.fit(resume=False)
    assert again.calls == [(p, s) for s in (1, 2, 3, 4) for p in order]


def test_a_checkpoint_from_before_callbacks_hands_its_extra_state_over(tmp_path):
    t = trainer(tmp_path, [], steps=2)
    t.fit(resume=False)
    state = torch.load(tmp_path / "trainer.pt", weights_only=False)
    state.pop("callbacks", None)
    state["extra"] = {"calls": [["after_step", 1]]}
    tally = Tally()
    t2 = trainer(tmp_path, [tally], steps=2)
    t2.load_state_dict(state)
    assert tally.calls == [("after_step", 1)]


def test_callbacks_are_checked(tmp_path):
    with pytest.raises(TypeError, match="callbacks must be TrainerCallback objects"):
        trainer(tmp_path, [lambda *a: None])
    with pytest.raises(ValueError, match="two callbacks keep their state under one key"):
        trainer(tmp_path, [Tally(), Tally()])

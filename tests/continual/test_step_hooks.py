"""Per-step plugin hooks: a gradient-projection method (A-GEM) written outside the library."""

from dataclasses import dataclass
from typing import ClassVar

import pytest
import torch

from imanip.continual import ContinualLearner, LearnerConfig, Method, Scenario
from imanip.continual.plugins import Plugin, Replay
from imanip.data.batches import KeyframeBatches, to_policy_batch
from imanip.evaluation.offline import offline_evaluator
from imanip.objectives.action_loss import KeyframeActionLoss
from imanip.training import TrainConfig
from synthetic_data import synthetic_dataset


@dataclass
class AGEM(Plugin):
    """A-GEM (Chaudhry et al., 2019): when the step's gradient would raise the loss on the
    earlier skills' samples, project it onto the half-space where it does not."""

    kind: ClassVar[str] = "agem"
    rows: int = 2

    def start(self, config):
        self.old = []  # datasets of the earlier stages' skills
        self.calls = []
        self.dots_before = []
        self.dots_after = []
        self.projected = 0

    def _params(self, ctx):
        return [p for p in ctx.module.parameters() if p.requires_grad]

    def before_backward(self, ctx, step):
        self.calls.append(("before_backward", step))
        self.reference = None
        if not self.old:
            return
        rows = KeyframeBatches.from_datasets(self.old, seed=step).sample(self.rows)
        cfg = ctx.module.policy.config
        out = KeyframeActionLoss(ctx.module)(to_policy_batch(rows, cfg.scene_bounds, cfg.voxel_size))
        loss = sum(v for k, v in out.items() if k.startswith("loss_"))
        params = self._params(ctx)
        grads = torch.autograd.grad(loss, params, allow_unused=True)
        self.reference = [torch.zeros_like(p) if g is None else g for p, g in zip(params, grads)]

    def after_backward(self, ctx, step):
        self.calls.append(("after_backward", step))
        if self.reference is None:
            return
        params = self._params(ctx)
        grads = [torch.zeros_like(p) if p.grad is None else p.grad for p in params]
        dot = sum((g * r).sum() for g, r in zip(grads, self.reference))
        ref_sq = sum((r * r).sum() for r in self.reference)
        self.dots_before.append(float(dot))
        if dot < 0 and ref_sq > 0:
            self.projected += 1
            for p, g, r in zip(params, grads, self.reference):
                p.grad = g - dot / ref_sq * r
        after = [torch.zeros_like(p) if p.grad is None else p.grad for p in params]
        self.dots_after.append(float(sum((g * r).sum() for g, r in zip(after, self.reference))))

    def after_update(self, ctx, step):
        self.calls.append(("after_update", step))

    def after_training(self, ctx):
        self.old.extend(ctx.datasets[s] for s in ctx.stage.new)


@pytest.fixture(scope="module")
def datasets():
    return {f"s{i}": synthetic_dataset(n=8, seed=i, skill=f"s{i}") for i in range(2)}


BASE_STEPS = 15


@pytest.fixture(scope="module")
def conflicting():
    """s1 asks the opposite of s0 on the same observations (mirrored targets, the other grip),
    so its gradient points against s0's and a projection has something to do."""
    old, new = synthetic_dataset(n=8, seed=0, skill="s0"), synthetic_dataset(n=8, seed=0, skill="s1")
    new.meta["instructions"] = old.meta["instructions"]  # the very same inputs, one scene in every row
    one = torch.zeros(8, dtype=torch.long)
    old.data, new.data = old.data[one].clone(), new.data[one].clone()
    action = new.data["action"]
    action["position"][:, :2] *= -1
    action["rot_idx"] = (action["rot_idx"] + 36) % 72
    action["grip"] = 1 - action["grip"]
    action["collision"] = 1 - action["collision"]
    return {"s0": old, "s1": new}


def _run(datasets, out, plugins, steps=3, base_steps=None, lr=None):
    extra = {} if lr is None else dict(lr=lr)
    config = LearnerConfig(train=TrainConfig(steps=steps, batch_size=2, warmup_steps=1, checkpoint_every=1,
                                             progress=False, **extra), stats_batch=4, base_steps=base_steps)
    learner = ContinualLearner(Scenario.parse("B1-1N1", ["s0", "s1"]), Method("agem", plugins), datasets,
                               offline_evaluator(datasets), out, config, log=lambda *_: None)
    return learner, learner.run()


def test_a_gradient_projection_plugin_runs_inside_every_step(conflicting, tmp_path):
    agem = AGEM()
    # the base fits s0's one scene first, so s0's gradient is its targets' and not the untrained
    # network's common drift (which points the same way for any targets)
    learner, doc = _run(conflicting, tmp_path, (agem,), base_steps=BASE_STEPS, lr=3e-3)
    plugin = learner.plugins[0]
    # three hooks per step, in the trainer's order, steps counted from 1, in both stages
    hooks = ("before_backward", "after_backward", "after_update")
    base = [(h, s) for s in range(1, BASE_STEPS + 1) for h in hooks]
    assert plugin.calls == base + [(h, s) for s in (1, 2, 3) for h in hooks]
    # the second stage projected: no applied gradient points against the old skill's
    # (a projected dot product is zero up to float rounding, relative to what it was)
    assert len(plugin.dots_after) == 3
    assert all(a >= -1e-4 * abs(b) - 1e-6 for b, a in zip(plugin.dots_before, plugin.dots_after)), plugin.dots_after
    # and the projection really acted: a step whose gradient pointed against the old skill's
    # was turned onto the half-space's boundary (its dot product from negative to ~0)
    turned = [(b, a) for b, a in zip(plugin.dots_before, plugin.dots_after) if b < 0]
    assert plugin.projected == len(turned) >= 1, plugin.dots_before
    assert all(abs(a) <= 1e-4 * abs(b) for b, a in turned), turned
    assert set(doc["stages"][1]["success"]) == {"s0", "s1"}


def test_step_hooks_do_not_change_a_method_that_has_none(datasets, tmp_path):
    """A plugin that only observes leaves the stage's result to the last digit."""

    @dataclass
    class Watch(Plugin):
        kind: ClassVar[str] = "watch"

        def start(self, config):
            self.steps = []

        def after_update(self, ctx, step):
            self.steps.append(step)

    _, plain = _run(datasets, tmp_path / "plain", (Replay("random"),))
    learner, watched = _run(datasets, tmp_path / "watched", (Replay("random"), Watch()))
    assert learner.plugins[1].steps == [1, 2, 3, 1, 2, 3]
    assert [s["final_loss"] for s in plain["stages"]] == [s["final_loss"] for s in watched["stages"]]


def test_a_misspelt_hook_is_refused_when_the_method_is_built():
    @dataclass
    class Typo(Plugin):
        kind: ClassVar[str] = "typo"

        def after_stpe(self, ctx, step, scalars):
            pass

    with pytest.raises(ValueError, match=r"'after_stpe' is not a hook.*did you mean 'after_step'"):
        Method("m", (Typo(),))

    @dataclass
    class Prefixed(Plugin):
        kind: ClassVar[str] = "prefixed"

        def on_batch(self, ctx):
            pass

    with pytest.raises(ValueError, match="'on_batch' is not a hook"):
        Method("m", (Prefixed(),))

    @dataclass
    class Helper(Plugin):
        kind: ClassVar[str] = "helper"

        def weights(self):  # an ordinary public helper is allowed
            return 1

    Method("m", (Helper(),))

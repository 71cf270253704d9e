"""The cpu policy fits one recorded demo on every head: the floor under everything else.

Before GroupNorm in the conv stacks and the standardised proprio reaching the heads,
this model stayed at 11-39% after 400 steps (the gripper at its label prior).

The demo's frames that already stand at their target keyframe are left out, as in
training (``arrival_radius``): they look like the next keyframe observation but carry the
other label, so no policy can fit both, and the closed loop never visits them. Without
that, in float32, the gripper head fitted 17 of the 18 samples at 400 steps.

Marked slow: on a CPU without native bf16 the 400 steps take several minutes. Run it with
``pytest -m slow`` (``.ci/run`` does).
"""

import pytest

from imanip.data.dataset import KeyframeDataset
from imanip.data.recording import record_skill
from imanip.evaluation.offline import action_match
from imanip.objectives.action_loss import KeyframeActionLoss
from imanip.data.batches import KeyframeBatches
from imanip.models.factory import make_policy
from imanip.training.trainer import StageTrainer, TrainConfig

pytestmark = [pytest.mark.sim, pytest.mark.slow]
ARRIVAL_RADIUS = 0.03


def test_cpu_policy_fits_one_turn_tap_demo_within_400_steps(simulator):
    samples, meta, _ = record_skill("turn_tap", 1, seed=0)
    demo = KeyframeDataset(samples, meta)
    module = make_policy("cpu", meta["bounds"], seed=0, datasets=[demo])
    cfg = TrainConfig(steps=400, batch_size=4, lr=1e-3, warmup_steps=100, augment=False, progress=False,
                      checkpoint_every=0)
    batches = KeyframeBatches.from_datasets([demo], seed=0, arrival_radius=ARRIVAL_RADIUS)
    trainer = StageTrainer(module, [KeyframeActionLoss(module)], batches, cfg)
    drawn = demo.take(~batches.sampler.arrived(demo.data, len(demo)))
    assert 0 < len(drawn) < len(demo)
    history = []
    for stop in (200, 300, 400):
        trainer.fit(resume=False, stop_after=stop - trainer.step)
        match = action_match(module, drawn, batch=16)
        history.append((trainer.step, match["all"]))
        if match["all"] == 1.0:
            break
    heads = {h: match[h] for h in ("trans", "rot", "grip", "collision", "all")}
    assert heads == {h: 1.0 for h in heads}, f"match per head {heads}; (step, all) {history}"
    assert match["position_error_m"] < 0.01

"""The cpu policy fits one recorded demo on every head: the floor under everything else.

Before GroupNorm in the conv stacks and the standardised proprio reaching the heads,
this model stayed at 11-39% after 400 steps (the gripper at its label prior).

Marked slow: on a CPU without native bf16 the 400 steps take 9 minutes (555 s in one full
suite run), more than the rest of the suite's slowest tests together. In that run, in
float32 and with the per-stage seeding, the gripper head fitted 17 of the 18 samples at
400 steps (every other head 100 %); with bf16 autocast and the old seeding it had fitted
all 18 by step 300. Run it with ``pytest -m slow``.
"""

import pytest

from imanip.data.dataset import KeyframeDataset
from imanip.data.recording import record_skill
from imanip.evaluation.offline import action_match
from imanip.objectives.action_loss import KeyframeActionLoss
from imanip.data.batches import KeyframeBatches
from imanip.training.single import make_policy
from imanip.training.trainer import StageTrainer, TrainConfig

pytestmark = [pytest.mark.sim, pytest.mark.slow]


def test_cpu_policy_fits_one_turn_tap_demo_within_400_steps(simulator):
    samples, meta, _ = record_skill("turn_tap", 1, seed=0)
    demo = KeyframeDataset(samples, meta)
    module = make_policy("cpu", meta["bounds"], seed=0, datasets=[demo])
    cfg = TrainConfig(steps=400, batch_size=4, lr=1e-3, warmup_steps=100, augment=False, progress=False,
                      checkpoint_every=0)
    trainer = StageTrainer(module, [KeyframeActionLoss(module)], KeyframeBatches.from_datasets([demo], seed=0), cfg)
    history = []
    for stop in (200, 300, 400):
        trainer.fit(resume=False, stop_after=stop - trainer.step)
        match = action_match(module, demo, batch=16)
        history.append((trainer.step, match["all"]))
        if match["all"] == 1.0:
            break
    heads = {h: match[h] for h in ("trans", "rot", "grip", "collision", "all")}
    assert heads == {h: 1.0 for h in heads}, f"match per head {heads}; (step, all) {history}"
    assert match["position_error_m"] < 0.01

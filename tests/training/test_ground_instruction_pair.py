"""The cpu policy can read its instruction: one scene, two variations, two answers.

Both demos start from the same observation (the same tap layout, the robot at rest) and
differ only in their instruction ("turn left tap" / "turn right tap") and so in their
first keyframe. A policy that ignores the instruction can at best put half its mass on
each tap and match one of the two first keyframes; fitting both needs the instruction.

PerAct's route alone (the instruction as tokens in the Perceiver's input cross-attention)
stayed at one of two after 600 steps on this pair (docs/results.md); with the pooled
instruction on every voxel token and the decoder's FiLM (``language_film``) the pair
separates within 200 steps. This test keeps that capacity from regressing.

Marked slow: recording two demos and 200-400 steps take several minutes on two cores.
"""

import pytest

from imanip.data.batches import KeyframeBatches
from imanip.data.dataset import KeyframeDataset
from imanip.data.recording import record_skill
from imanip.evaluation.grounding import instruction_sensitivity
from imanip.objectives.action_loss import KeyframeActionLoss
from imanip.models.factory import make_policy
from imanip.training.trainer import StageTrainer, TrainConfig

pytestmark = [pytest.mark.sim, pytest.mark.slow]


def test_cpu_policy_with_language_film_separates_one_scene_in_two_variations(simulator):
    samples, meta, _ = record_skill("turn_tap", 2, seed=0, variations_per_scene=2)
    pair = KeyframeDataset(samples, meta)
    assert sorted(set(meta["instructions"])) == ["turn left tap", "turn right tap"]
    first = pair.take((pair.data["keyframe_idx"] == 0) & pair.data["is_keyframe_obs"].bool())
    assert len(first) == 2
    # the same start, two different targets: only the instruction can tell them apart
    assert (first.data["obs", "low_dim"][0] == first.data["obs", "low_dim"][1]).all()
    assert (first.data["action", "position"][0] - first.data["action", "position"][1]).norm() > 0.1

    module = make_policy("cpu", meta["bounds"], seed=0, datasets=[pair], language_film=True)
    cfg = TrainConfig(steps=400, batch_size=4, lr=1e-3, warmup_steps=100, augment=False, progress=False,
                      checkpoint_every=0)
    trainer = StageTrainer(module, [KeyframeActionLoss(module)], KeyframeBatches.from_datasets([pair], seed=0), cfg)
    history = []
    for stop in (200, 300, 400):
        trainer.fit(resume=False, stop_after=stop - trainer.step)
        result = instruction_sensitivity(module, first)
        history.append((trainer.step, result["first_keyframe"], result["moved"]))
        if result["first_keyframe"] == 1.0:
            break
    assert result["first_keyframe"] == 1.0, f"(step, first keyframe match, moved) {history}"
    assert result["moved"] == 1.0, f"swapping the instruction must move both predictions: {history}"

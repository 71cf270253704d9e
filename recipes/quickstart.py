"""Quickstart: a small, real skill-incremental run (the README's main job).

Two base skills (open_drawer, turn_tap), then one new skill (slide_block): B2-1N1. Demos are
recorded by the scripted experts in the simulator and every stage is evaluated in closed
loop. ``budget=cpu`` starts from the base policy the project trained and ships
(``docs/results/policies/b2_base.pt``: 20 demos per skill, 2500 steps, its command in the
sidecar ``b2_base.json``), so the base stage trains 0 steps. It teaches slide_block in 1500
steps with ``heads_contrast``: the new skill gets its own copy of the voxel encoder, the word
embeddings and the decoder (the shared parts stay frozen, so the old skills keep their
outputs), and learns from 60 demos, 15 scenes each shown under 4 of its instructions, with the
instruction contrast (the same scene under another colour must not lead to the same block).
The paper's iManip forgets through the shared decoder on this base and does not learn
slide_block at this budget (docs/results.md, "The continual stage"); ``--set
methods=heads_contrast,imanip,finetune`` runs them side by side. ``--set base_policy=none
--set base_steps=2500`` trains the base here instead (about 30 minutes more on two cores).
``budget=smoke`` takes a few minutes (CI); ``budget=paper`` uses the paper's settings.

    imanip run recipes/quickstart.py [--set budget=smoke] [--set methods=heads_contrast,imanip,finetune]
"""

from pathlib import Path

from imanip.experiment import EXPERIMENT_KEYS, run_experiment
from imanip.experiment_config import KEYFRAME_SAMPLING, NO_AUGMENTATION, SMOKE_BUDGET

CONFIG = dict(
    EXPERIMENT_KEYS,
    scenario="B2-1N1",
    skills=["open_drawer", "turn_tap", "slide_block"],
    methods=["heads_contrast"],
)

#: the shared base of open_drawer and turn_tap, trained by benchmarks/learning.py (b2_base.json)
SHARED_BASE = Path(__file__).resolve().parents[1] / "docs" / "results" / "policies" / "b2_base.pt"

BUDGETS = {
    # two demos of the new skill in two variations: the smoke run reaches the contrast too
    "smoke": dict(SMOKE_BUDGET, new_demos=2, new_variations_per_scene=2),
    "cpu": dict(demos=20, new_demos=60, new_variations_per_scene=4, base_policy=str(SHARED_BASE), base_steps=0,
                steps=1500, batch_size=4, warmup_steps=200, episodes=10, **KEYFRAME_SAMPLING, **NO_AUGMENTATION),
    "paper": dict(demos=20, base_steps=100_000, steps=100_000, batch_size=1, lr=0.002, episodes=25, policy="paper",
                  **KEYFRAME_SAMPLING),
}


def main(config, out, resume=False):
    return run_experiment(config, out, resume)

"""Quickstart: a small, real skill-incremental run (the README's main job).

Two base skills, then one new skill (B2-1N1) with iManip: demos recorded by the scripted
experts in the simulator, the voxel policy trained on them, each stage evaluated in
closed loop. ``budget=cpu`` (20 demos, 2500 base steps, 800 steps for the new skill,
``KEYFRAME_SAMPLING``, no augmentation) ended the base stage with open_drawer 50 %,
turn_tap 80 % on two CPU cores without native bf16 (docs/results.md, "The quickstart");
``budget=smoke`` takes a few
minutes (CI); ``budget=paper`` uses the paper's settings.

    imanip run recipes/quickstart.py [--set budget=smoke] [--set methods=imanip,finetune]
"""

from imanip.experiment import EXPERIMENT_KEYS, run_experiment
from imanip.experiment_config import KEYFRAME_SAMPLING, NO_AUGMENTATION, SMOKE_BUDGET

CONFIG = dict(
    EXPERIMENT_KEYS,
    scenario="B2-1N1",
    skills=["open_drawer", "turn_tap", "slide_block"],
    methods=["imanip"],
)

BUDGETS = {
    "smoke": SMOKE_BUDGET,
    "cpu": dict(demos=20, base_steps=2500, steps=800, batch_size=4, warmup_steps=200, episodes=10, **KEYFRAME_SAMPLING,
                **NO_AUGMENTATION),
    "paper": dict(demos=20, base_steps=100_000, steps=100_000, batch_size=1, lr=0.002, episodes=25, policy="paper",
                  **KEYFRAME_SAMPLING),
}


def main(config, out, resume=False):
    return run_experiment(config, out, resume)

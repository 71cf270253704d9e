"""The ablation (R1 nothing, R2 + temporal replay, R3 + Extendable PerceiverIO, full iManip).

On B5-1N1 by default; ``--set scenario=B5-5N1`` for the paper's second column.

    imanip run recipes/ablation.py --set budget=cpu
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _budgets import BUDGETS  # noqa: E402

from imanip.experiment import EXPERIMENT_KEYS, run_experiment  # noqa: E402

CONFIG = dict(EXPERIMENT_KEYS, scenario="B5-1N1", methods=["r1", "r2", "r3", "imanip"])


def main(config, out, resume=False):
    return run_experiment(config, out, resume)

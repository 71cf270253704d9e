"""Other continual methods against iManip on B5-5N1: ER, EWC, LwF.

    imanip run recipes/other_methods.py --set budget=cpu
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _budgets import BUDGETS  # noqa: E402

from imanip.experiment import EXPERIMENT_KEYS, run_experiment  # noqa: E402

CONFIG = dict(EXPERIMENT_KEYS, scenario="B5-5N1", methods=["er", "ewc", "lwf", "imanip"])


def main(config, out, resume=False):
    return run_experiment(config, out, resume)

"""The paper's main comparison: B5-5N1 with finetune, TIB, iManip and joint training (upper bound).

    imanip run recipes/main_table.py --set budget=cpu [--set seeds=0,1]
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _budgets import BUDGETS  # noqa: E402

from imanip.experiment import EXPERIMENT_KEYS, run_experiment  # noqa: E402

CONFIG = dict(EXPERIMENT_KEYS, scenario="B5-5N1", methods=["finetune", "tib", "imanip", "joint"])


def main(config, out, resume=False):
    return run_experiment(config, out, resume)

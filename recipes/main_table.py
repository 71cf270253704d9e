"""The paper's main comparison: B5-5N1 with finetune, TIB, iManip, joint training (upper bound)
and ours, per-skill adapters (chosen on B5-1N1's held-out seeds, docs/results.md).

    imanip run recipes/main_table.py --set budget=cpu [--set seeds=0,1]
"""

from imanip.experiment import EXPERIMENT_KEYS, run_experiment
from imanip.experiment_config import STUDY_BUDGETS, STUDY_FROM_SHARED_BASE

#: cpu: from the shared base policy of the five base skills, 800 steps per stage, probed
BUDGETS = dict(STUDY_BUDGETS, cpu=STUDY_FROM_SHARED_BASE)

CONFIG = dict(EXPERIMENT_KEYS, scenario="B5-5N1", methods=["finetune", "tib", "imanip", "joint", "adapters"])


def main(config, out, resume=False):
    return run_experiment(config, out, resume)

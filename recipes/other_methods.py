"""Other continual methods against iManip on B5-5N1: ER, EWC, LwF.

    imanip run recipes/other_methods.py --set budget=cpu
"""

from imanip.experiment import EXPERIMENT_KEYS, run_experiment
from imanip.experiment_config import STUDY_BUDGETS as BUDGETS

CONFIG = dict(EXPERIMENT_KEYS, scenario="B5-5N1", methods=["er", "ewc", "lwf", "imanip"])


def main(config, out, resume=False):
    return run_experiment(config, out, resume)

"""The other incremental setups of the paper: B5-1N5, B2-4N2, B3-2N3 with iManip.

    imanip run recipes/setups.py --set budget=cpu [--set methods=tib,imanip]
"""

from pathlib import Path

from imanip.experiment import EXPERIMENT_KEYS, run_experiment
from imanip.experiment_config import STUDY_BUDGETS as BUDGETS

CONFIG = dict(EXPERIMENT_KEYS, methods=["imanip"], scenarios=["B5-1N5", "B2-4N2", "B3-2N3"])


def main(config, out, resume=False):
    docs = []
    for spec in config["scenarios"]:
        docs += run_experiment(dict(config, scenario=spec), Path(out) / spec, resume)
    return docs

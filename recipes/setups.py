"""The other incremental setups of the paper: B5-1N5, B2-4N2, B3-2N3 with iManip.

    imanip run recipes/setups.py --set budget=cpu [--set methods=tib,imanip]
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _budgets import BUDGETS  # noqa: E402

from imanip.experiment import EXPERIMENT_KEYS, run_experiment  # noqa: E402

CONFIG = dict(EXPERIMENT_KEYS, methods=["imanip"], scenarios=["B5-1N5", "B2-4N2", "B3-2N3"])


def main(config, out, resume=False):
    docs = []
    for spec in config["scenarios"]:
        docs += run_experiment(dict(config, scenario=spec), Path(out) / spec, resume)
    return docs

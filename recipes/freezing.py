"""The freezing table: which parts iManip trains on a new skill (B5-1N1).

Rows: nothing frozen, encoder, PerceiverIO, decoder, encoder + PerceiverIO (the paper's
choice). Each run's report lists trainable/total parameters, steps to plateau and time.

    imanip run recipes/freezing.py --set budget=cpu
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _budgets import BUDGETS  # noqa: E402

from imanip.experiment import EXPERIMENT_KEYS, run_experiment  # noqa: E402

CONFIG = dict(EXPERIMENT_KEYS, scenario="B5-1N1", methods=["imanip"],
              policies=["none", "encoder", "perceiver", "decoder", "encoder+perceiver"])


def main(config, out, resume=False):
    docs = []
    for policy in config["policies"]:
        docs += run_experiment(dict(config, freeze=policy), Path(out) / f"freeze_{policy.replace('+', '_')}", resume)
    return docs

"""The freezing table: which parts iManip trains on a new skill (B5-1N1).

Rows: nothing frozen, encoder, PerceiverIO, decoder, encoder + PerceiverIO (the paper's
choice). Each run's report lists trainable/total parameters, steps to plateau and time.

    imanip run recipes/freezing.py --set budget=cpu
"""

from pathlib import Path

from imanip.experiment import EXPERIMENT_KEYS, run_experiment
from imanip.experiment_config import STUDY_BUDGETS as BUDGETS

CONFIG = dict(EXPERIMENT_KEYS, scenario="B5-1N1", methods=["imanip"],
              policies=["none", "encoder", "perceiver", "decoder", "encoder+perceiver"])


def main(config, out, resume=False):
    docs = []
    for policy in config["policies"]:
        docs += run_experiment(dict(config, freeze=policy), Path(out) / f"freeze_{policy.replace('+', '_')}", resume)
    return docs

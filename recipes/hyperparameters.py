"""Hyper-parameter sweeps of iManip on B5-1N1 (the paper's appendix): replays per keyframe,
action-prompt length, lambda_dis and d_new, one at a time around the paper's values.

    imanip run recipes/hyperparameters.py --set budget=cpu [--set sweep=prompt_length]
"""

from pathlib import Path

from imanip.experiment import EXPERIMENT_KEYS, run_experiment
from imanip.experiment_config import STUDY_BUDGETS as BUDGETS

SWEEPS = {
    "per_keyframe": [1, 2, 4, 8],
    "prompt_length": [4, 8, 16, 32],
    "distill_weight": [0.0001, 0.001, 0.01, 0.1],
    "extend_dim": [4, 8, 16, 32],
}

CONFIG = dict(EXPERIMENT_KEYS, scenario="B5-1N1", methods=["imanip"], sweep="all")


def main(config, out, resume=False):
    names = list(SWEEPS) if config["sweep"] == "all" else [config["sweep"]]
    unknown = [n for n in names if n not in SWEEPS]
    if unknown:
        raise ValueError(f"sweep {unknown}: choose one of {list(SWEEPS)} or all")
    docs = []
    for name in names:
        for value in SWEEPS[name]:
            docs += run_experiment(dict(config, **{name: value}), Path(out) / f"{name}_{value}", resume)
    return docs

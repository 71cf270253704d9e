"""Replay strategies inside iManip on B5-1N1: herding, hard-sample, whole episode, random, temporal.

Each keeps the same memory size (2 exemplars per keyframe index of each old skill).

    imanip run recipes/replay_methods.py --set budget=cpu
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _budgets import BUDGETS  # noqa: E402

from imanip.experiment import EXPERIMENT_KEYS, run_experiment  # noqa: E402

CONFIG = dict(EXPERIMENT_KEYS, scenario="B5-1N1", methods=["imanip"],
              selectors=["herding", "hard", "episode", "random", "temporal"])


def main(config, out, resume=False):
    docs = []
    for selector in config["selectors"]:
        cfg = dict(config, selector=selector)
        docs += run_experiment(cfg, Path(out) / f"replay_{selector}", resume)
    return docs

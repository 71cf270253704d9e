"""Replay strategies inside iManip on B5-1N1: herding, hard-sample, whole episode, random, temporal.

Each keeps the same memory size (2 exemplars per keyframe index of each old skill).

    imanip run recipes/replay_methods.py --set budget=cpu
"""

from pathlib import Path

from imanip.experiment import EXPERIMENT_KEYS, run_experiment
from imanip.experiment_config import STUDY_BUDGETS, STUDY_FROM_SHARED_BASE

#: cpu: from the shared base policy of the five base skills, 800 steps per stage, probed
BUDGETS = dict(STUDY_BUDGETS, cpu=STUDY_FROM_SHARED_BASE)

CONFIG = dict(EXPERIMENT_KEYS, scenario="B5-1N1", methods=["imanip"],
              selectors=["herding", "hard", "episode", "random", "temporal"])


def main(config, out, resume=False):
    docs = []
    for selector in config["selectors"]:
        cfg = dict(config, selector=selector)
        docs += run_experiment(cfg, Path(out) / f"replay_{selector}", resume)
    return docs

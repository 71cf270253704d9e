"""Replay strategies inside iManip on B5-1N1: herding, hard-sample, whole episode, random,
temporal, all with the same memory size (2 exemplars per keyframe index of each old skill);
then the temporal strategy with other memory sizes (1 and 5 per keyframe index).

    imanip run recipes/replay_methods.py --set budget=cpu [--set seeds=0,1]
    imanip run recipes/replay_methods.py --set selectors=temporal --set memory_sizes=1,5

Each strategy's runs go to ``OUT/replay_<selector>``, each other size's to
``OUT/replay_temporal_<k>perkeyframe``.
"""

from pathlib import Path

from imanip.experiment import EXPERIMENT_KEYS, run_experiment
from imanip.experiment_config import STUDY_BUDGETS, STUDY_FROM_SHARED_BASE

#: cpu: from the shared base policy of the five base skills, 800 steps per stage, probed
BUDGETS = dict(STUDY_BUDGETS, cpu=STUDY_FROM_SHARED_BASE)

#: the memory size every strategy is compared at (iManip's own: 2 per keyframe index)
PER_KEYFRAME = 2

CONFIG = dict(EXPERIMENT_KEYS, scenario="B5-1N1", methods=["imanip"],
              selectors=["herding", "hard", "episode", "random", "temporal"], memory_sizes=[1, 5])


def main(config, out, resume=False):
    docs = []
    for selector in config["selectors"]:
        cfg = dict(config, selector=selector, per_keyframe=PER_KEYFRAME)
        docs += run_experiment(cfg, Path(out) / f"replay_{selector}", resume)
    for size in config["memory_sizes"]:
        if size == PER_KEYFRAME:
            continue  # the temporal row above
        cfg = dict(config, selector="temporal", per_keyframe=int(size))
        docs += run_experiment(cfg, Path(out) / f"replay_temporal_{size}perkeyframe", resume)
    return docs

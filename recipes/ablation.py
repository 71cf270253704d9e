"""The ablation (R1 nothing, R2 + temporal replay, R3 + Extendable PerceiverIO, full iManip),
with ours (per-skill adapters) beside it: what keeps the old skills, replay, the extendable
parts or the skill's own parts.

On B5-1N1 by default; ``--set scenario=B5-5N1`` for the paper's second column.

    imanip run recipes/ablation.py --set budget=cpu
"""

from imanip.experiment import EXPERIMENT_KEYS, run_experiment
from imanip.experiment_config import STUDY_BUDGETS, STUDY_FROM_SHARED_BASE

#: cpu: from the shared base policy of the five base skills, 800 steps per stage, probed
BUDGETS = dict(STUDY_BUDGETS, cpu=STUDY_FROM_SHARED_BASE)

CONFIG = dict(EXPERIMENT_KEYS, scenario="B5-1N1", methods=["r1", "r2", "r3", "imanip", "adapters"])


def main(config, out, resume=False):
    return run_experiment(config, out, resume)

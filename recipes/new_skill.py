"""One incremental step from a trained base policy: ``B<n>-1N<m>``, the old skills the base
file's, the new ones named by ``new``; probed (the stage's per-step old/new match).

    imanip run recipes/new_skill.py --set new=slide_block --set methods=adapters --set seeds=0,1
    imanip run recipes/new_skill.py --set base_policy=docs/results/policies/b2_base.pt --set new=slide_block

Every method starts from the same weights (``base_steps=0``) and the base's closed loop is
simulated once (the evaluation cache). ``old=skill,skill`` names the old skills when the
base file's sidecar does not.
"""

from imanip.experiment import EXPERIMENT_KEYS, run_experiment
from imanip.experiment_config import SHARED_BASE, SMOKE_BUDGET, STUDY_BUDGETS, STUDY_FROM_SHARED_BASE
from imanip.new_skills import new_skill_config

#: cpu: the study's budget (800 steps, probed at 0/200/400 with 5 held-out demos per skill)
BUDGETS = dict(STUDY_BUDGETS, smoke=dict(SMOKE_BUDGET, probe_at=[0]), cpu=STUDY_FROM_SHARED_BASE)

CONFIG = dict(EXPERIMENT_KEYS, base_policy=SHARED_BASE, new=["slide_block"], old=[], methods=["imanip"])


def main(config, out, resume=False):
    return run_experiment(new_skill_config(config), out, resume)

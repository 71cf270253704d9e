"""Skill orders by horizon (B5-5N1): new skills added short-first, medium-first, long-first.

The horizon class of each skill comes from its measured mean keyframes (``imanip skills``).

    imanip run recipes/skill_orders.py --set budget=cpu
"""

from pathlib import Path

from imanip.experiment import EXPERIMENT_KEYS, run_experiment
from imanip.experiment_config import STUDY_BUDGETS as BUDGETS

CONFIG = dict(EXPERIMENT_KEYS, scenario="B5-5N1", methods=["imanip"], orders=["short", "medium", "long"])


def main(config, out, resume=False):
    from imanip.suite_info import describe_skills
    from imanip_envs.suites import PAPER

    horizon = {r["name"]: r["horizon"] for r in describe_skills(measure_seeds=2)}
    base, new = list(PAPER.skills[:5]), list(PAPER.skills[5:])
    rank = {"short": 0, "medium": 1, "long": 2}
    docs = []
    for first in config["orders"]:
        order = sorted(new, key=lambda s: (rank[horizon[s]] - rank[first]) % 3)
        docs += run_experiment(dict(config, skills=base + order), Path(out) / f"order_{first}_first", resume)
    return docs

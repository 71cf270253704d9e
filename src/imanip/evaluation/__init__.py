"""Closed-loop evaluation of a policy in the simulator."""

from .rollout import EVAL_SEED_BASE, evaluate_skills, policy_action

__all__ = ["EVAL_SEED_BASE", "evaluate_skills", "policy_action"]

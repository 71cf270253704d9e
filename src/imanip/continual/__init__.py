"""The continual learner: scenarios, methods, hooks, the run loop, metrics."""

from .learner import ContinualLearner, LearnerConfig
from .methods import FREEZE_POLICIES, PRESETS, Method, preset
from .metrics import compute_metrics
from .scenario import Scenario, Stage

__all__ = ["ContinualLearner", "LearnerConfig", "Method", "preset", "PRESETS", "FREEZE_POLICIES",
           "compute_metrics", "Scenario", "Stage"]

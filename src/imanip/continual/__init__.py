"""The continual learner: scenarios, methods as plugins, the stage loop, metrics."""

from .learner import ContinualLearner, LearnerConfig
from .methods import FREEZE_POLICIES, PRESETS, Method, preset
from .plugins import (
    EWC, PLUGINS, Distillation, Extension, Freeze, JointTraining, LwF, Plugin, Prompts, Replay, StageContext,
    TeacherPlugin,
)
from .metrics import compute_metrics
from .scenario import Scenario, Stage

__all__ = ["ContinualLearner", "LearnerConfig", "Method", "preset", "PRESETS", "FREEZE_POLICIES",
           "compute_metrics", "Scenario", "Stage", "Plugin", "StageContext", "TeacherPlugin", "PLUGINS", "Replay",
           "Prompts", "Extension", "Freeze", "Distillation", "LwF", "EWC", "JointTraining"]

"""Continual-method plugins: each one file, each owning its state and its share of the checkpoint.

A method (:class:`~imanip.continual.methods.Method`) is a name and a list of configured
plugins; :data:`PLUGINS` maps each plugin's ``kind`` to its class, and a new plugin is a
subclass of :class:`Plugin` (it need not be registered to be used in a method).
"""

from .adapters import SkillAdapters
from .anchor import Anchor
from .base import HOOKS, Plugin, PluginCallbacks, StageContext, check_hooks
from .contrast import InstructionContrast
from .distillation import Distillation
from .ewc import EWC
from .freezing import FREEZE_POLICIES, Freeze, freeze_groups
from .growth import Extension, Prompts
from .heads import SkillHeads
from .joint import JointTraining
from .lwf import LwF
from .replay import Replay, sample_stats
from .teacher import TeacherPlugin, make_teacher

PLUGINS = {cls.kind: cls for cls in (Replay, Prompts, Extension, Freeze, Distillation, LwF, EWC, JointTraining,
                                     InstructionContrast, SkillHeads, Anchor, SkillAdapters)}

__all__ = [
    "Plugin", "StageContext", "HOOKS", "check_hooks", "PluginCallbacks", "TeacherPlugin", "Replay", "Prompts", "Extension", "Freeze", "Distillation", "LwF",
    "EWC", "JointTraining", "InstructionContrast", "SkillHeads", "SkillAdapters", "Anchor", "PLUGINS", "FREEZE_POLICIES", "freeze_groups", "make_teacher",
    "sample_stats",
]

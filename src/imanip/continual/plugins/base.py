"""The plugin interface: what a continual method adds to the learner's stage loop.

The learner (:class:`~imanip.continual.learner.ContinualLearner`) is a template; per stage it
calls, on every plugin of the method, in this order::

    before_stage(ctx)             before the model changes (a teacher copies it here)
    grow(ctx)                     add parameters (prompts, W_Q/W_K columns)
    freeze_parameters(ctx)        freeze parameter groups (all are trainable before)
    training_skills(ctx, skills)  which skills' data the stage trains on
    batch_source(ctx, source)     wrap the batch source (replay mixes its memory in)
    losses(ctx)                   loss modules added to the action loss
        ... the stage trains; after every step: after_step(ctx, step, scalars) ...
    after_training(ctx)           select exemplars, consolidate weights
        ... the stage is evaluated ...
    stage_record(ctx)             entries for the stage's row in results.json

and for the run checkpoint ``save(run_dir, completed) -> state`` (plain data, stored in
``run.pt``; a plugin may write its own folder beside it), ``load(run_dir, state)`` on
resume and ``committed(run_dir, state)`` once ``run.pt`` holds that state (the time to
delete what the previous one named).

A plugin is a dataclass: its fields are the options a user sets (``Method.configure``),
checked in ``__post_init__``; its state lives in attributes it creates in
``start(config)`` (the learner's configuration, at the start of every run), so one
configured method can run many times. Every hook is optional.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Mapping, Optional


@dataclass
class StageContext:
    """What a plugin may read (and, for the model, change) during one stage."""

    module: Any
    stage: Any
    #: skill -> KeyframeDataset
    datasets: Mapping
    #: skill -> its index in the scenario (the ``skill_id`` of its samples)
    skill_ids: Mapping[str, int]
    #: the learner's configuration (:class:`~imanip.continual.learner.LearnerConfig`)
    config: Any
    #: this stage's training configuration (its ``seed`` is the stage's seed)
    train: Any
    out: Path
    log: Any = print
    #: set by the learner after ``training_skills``
    skills: tuple = ()
    #: anything plugins hand each other within a stage
    shared: dict = field(default_factory=dict)

    @property
    def seed(self) -> int:
        return int(self.train.seed)


class Plugin:
    """Base class of continual-method plugins (see the module docstring)."""

    #: the plugin's name in method specs and checkpoints
    kind: ClassVar[str] = ""
    #: the option that switches the plugin on and off in ``Method.configure``
    #: (``None``, ``0`` or ``"none"`` removes the plugin; a value adds it with defaults)
    main_option: ClassVar[Optional[str]] = None

    def start(self, config) -> None:
        """Reset the plugin's state at the start of a run (``config``: the learner's)."""

    def before_stage(self, ctx: StageContext) -> None:
        pass

    def grow(self, ctx: StageContext) -> None:
        pass

    def freeze_parameters(self, ctx: StageContext) -> None:
        pass

    def training_skills(self, ctx: StageContext, skills: tuple) -> tuple:
        return skills

    def batch_source(self, ctx: StageContext, source):
        return source

    def losses(self, ctx: StageContext) -> list:
        return []

    def after_step(self, ctx: StageContext, step: int, scalars: dict) -> None:
        """After training step ``step`` (1-based) with its scalars (``loss``, ``loss_*``,
        ``grad_norm``). A plugin that measures must leave weights and random streams as they
        were, so a resumed stage still ends where an uninterrupted one does."""

    def after_training(self, ctx: StageContext) -> None:
        pass

    def stage_record(self, ctx: StageContext) -> dict:
        return {}

    def save(self, run_dir: Path, completed: int) -> Optional[dict]:
        return None

    def load(self, run_dir: Path, state: Optional[dict]) -> None:
        pass

    def committed(self, run_dir: Path, state: Optional[dict]) -> None:
        pass

    # -- options --------------------------------------------------------------------------
    @classmethod
    def option_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls) if f.init)

    def options(self) -> dict:
        return {name: getattr(self, name) for name in self.option_names()}

    def spec(self) -> dict:
        """Plain data naming the plugin and its options (results, checkpoints, loggers)."""
        return dict(kind=self.kind, **{k: list(v) if isinstance(v, tuple) else v for k, v in self.options().items()})

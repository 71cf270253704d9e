"""The plugin interface: what a continual method adds to the learner's stage loop.

The learner (:class:`~imanip.continual.learner.ContinualLearner`) is a template; per stage it
calls, on every plugin of the method, in this order::

    before_stage(ctx)             before the model changes (a teacher copies it here)
    grow(ctx)                     add parameters (prompts, W_Q/W_K columns)
    freeze_parameters(ctx)        freeze parameter groups (all are trainable before)
    training_skills(ctx, skills)  which skills' data the stage trains on
    batch_source(ctx, source)     wrap the batch source (replay mixes its memory in)
    losses(ctx)                   loss modules added to the action loss
    learning_rates(ctx)           {parameter group: multiplier} of the stage's learning rate
        ... the stage trains; in every step:
            before_backward(ctx, step)   .grad is free to use (the trainer zeroes it next)
            after_backward(ctx, step)    the step's gradients are in .grad, before clipping
                                         and the update (a gradient projection acts here)
            after_update(ctx, step)      the optimiser has updated the weights
            after_step(ctx, step, scalars)   the step's losses and gradient norm ...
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
configured method can run many times. Every hook is optional; a public method whose name
looks like a hook and is not one (``after_stpe``, ``on_step``) is refused when the method is
built (:func:`check_hooks`), since the learner would never call it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, ClassVar, Mapping, Optional

from ...training.callbacks import POINTS, TrainerCallback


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
    #: ``with ctx.averaged():`` the module holds what the stage will end on (the weights'
    #: average under ``train.ema_decay``, else the weights as they are), while it trains
    averaged: Callable[[], Any] = contextlib.nullcontext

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

    def learning_rates(self, ctx: StageContext) -> dict:
        """``{parameter group: multiplier of the stage's learning rate}`` for the groups this
        plugin trains at another rate (its adapters, say); the rest learn at the stage's."""
        return {}

    def before_backward(self, ctx: StageContext, step: int) -> None:
        """Before step ``step`` (1-based) computes its gradients: the ``.grad`` fields are free
        to use (a reference gradient, say), the trainer zeroes them after this hook."""

    def after_backward(self, ctx: StageContext, step: int) -> None:
        """The step's gradients are in ``.grad`` (averaged over ranks in a distributed run),
        before clipping and the optimiser's update: a plugin may change them in place."""

    def after_update(self, ctx: StageContext, step: int) -> None:
        """After the optimiser's update of step ``step`` (before the weight average's)."""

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

    @classmethod
    def overrides(cls, hook: str) -> bool:
        """Whether this plugin's class defines ``hook`` itself (the learner skips the others)."""
        return getattr(cls, hook) is not getattr(Plugin, hook)

    # -- options --------------------------------------------------------------------------
    @classmethod
    def option_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls) if f.init)

    def options(self) -> dict:
        return {name: getattr(self, name) for name in self.option_names()}

    def spec(self) -> dict:
        """Plain data naming the plugin and its options (results, checkpoints, loggers)."""
        return dict(kind=self.kind, **{k: list(v) if isinstance(v, tuple) else v for k, v in self.options().items()})


#: every hook the learner calls (see the module docstring)
HOOKS = ("start", "before_stage", "grow", "freeze_parameters", "training_skills", "batch_source", "losses",
         "learning_rates",
         "before_backward", "after_backward", "after_update", "after_step", "after_training", "stage_record",
         "save", "load", "committed")
_HOOK_PREFIXES = ("before_", "after_", "on_")


def check_hooks(plugin: Plugin) -> None:
    """Refuse a plugin whose class defines a public method named like a hook that is none:
    a misspelt hook would otherwise never run, silently."""
    cls = type(plugin)
    known = set(dir(Plugin))
    for klass in cls.__mro__:
        if klass is Plugin or not issubclass(klass, Plugin):
            continue
        for name, value in vars(klass).items():
            if name.startswith("_") or name in known or not callable(value):
                continue
            close = difflib.get_close_matches(name, HOOKS, n=1, cutoff=0.8)
            if close or name.startswith(_HOOK_PREFIXES):
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ValueError(f"plugin {cls.__name__}: {name!r} is not a hook, so the learner would never call "
                                 f"it{hint}; the hooks are {list(HOOKS)} (rename a helper with a leading '_')")


class PluginCallbacks(TrainerCallback):
    """The plugins' per-step hooks bound to a stage's context, as one trainer callback; false
    when no plugin defines any, so that the trainer's steps stay free of empty calls."""

    def __init__(self, plugins, ctx: StageContext):
        self.ctx = ctx
        self.by_hook = {name: [p for p in plugins if p.overrides(name)] for name in POINTS}

    def __bool__(self) -> bool:
        return any(self.by_hook.values())

    def before_backward(self, trainer, step: int) -> None:
        for p in self.by_hook["before_backward"]:
            p.before_backward(self.ctx, step)

    def after_backward(self, trainer, step: int) -> None:
        for p in self.by_hook["after_backward"]:
            p.after_backward(self.ctx, step)

    def after_update(self, trainer, step: int) -> None:
        for p in self.by_hook["after_update"]:
            p.after_update(self.ctx, step)

    def after_step(self, trainer, step: int, scalars: dict) -> None:
        for p in self.by_hook["after_step"]:
            p.after_step(self.ctx, step, scalars)

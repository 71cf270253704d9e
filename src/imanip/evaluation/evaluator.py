"""The evaluator contract of the continual learner, and the adapter for plain functions."""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any, Callable, Mapping, Optional, Protocol, Union, runtime_checkable

#: the context the learner hands every evaluator, by keyword
CONTEXT = ("stage", "out", "logger")

#: a skill's answer: its success rate, or a mapping with ``success`` and, optionally, the
#: per-episode lists (``seeds``, ``variations``, ``per_episode``, ...; see
#: :func:`imanip.continual.learner.split_evaluation`)
SkillAnswer = Union[float, Mapping[str, Any]]


@runtime_checkable
class Evaluator(Protocol):
    """``evaluate(module, skills, *, stage, out, logger) -> {skill: answer}``.

    ``module`` is the trained policy module (eval mode), ``skills`` the skills learned so
    far; ``stage`` is the stage's index, ``out`` the run folder (to film into), ``logger`` the
    run's TorchRL logger or None. The simulator's (:func:`imanip.evaluation.simulator.sim_evaluator`)
    and the offline one (:func:`imanip.evaluation.offline.offline_evaluator`) conform.
    """

    def __call__(self, module, skills: list, *, stage: Optional[int] = None, out: Optional[Path] = None,
                 logger=None) -> Mapping[str, SkillAnswer]: ...


def as_evaluator(fn: Callable) -> Evaluator:
    """``fn`` as an :class:`Evaluator`: as it is when it takes the context keywords (or
    ``**kwargs``), else wrapped to take and drop those it lacks. Decided once, here, so that
    a function of the wrong shape is refused before any training."""
    if not callable(fn):
        raise TypeError(f"evaluator: expected a callable (module, skills, ...), got {type(fn).__name__}")
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):  # a builtin or C callable: trust it with the full context
        return fn
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return fn
    positional = [p for p in params.values() if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    if len(positional) < 2 and not any(p.kind is p.VAR_POSITIONAL for p in params.values()):
        raise TypeError(f"evaluator {getattr(fn, '__name__', fn)!r}: takes {list(params)}, expected "
                        f"(module, skills) and optionally the keywords {list(CONTEXT)}")
    accepted = {k for k in CONTEXT if k in params}
    if accepted == set(CONTEXT):
        return fn

    def evaluate(module, skills, **context):
        return fn(module, skills, **{k: v for k, v in context.items() if k in accepted})

    evaluate.__wrapped__ = fn
    return evaluate

"""What a training stage calls back in every step: the one route from a learner to the trainer.

:class:`~imanip.training.trainer.StageTrainer` takes ``callbacks``, objects of
:class:`TrainerCallback` subclasses, and calls in every step (1-based step count), in the
callbacks' order:

    before_backward(trainer, step)   .grad is free to use (the trainer zeroes it next)
    after_backward(trainer, step)    the step's gradients, before clipping and the update
    after_update(trainer, step)      the optimiser has updated the weights
    after_step(trainer, step, scalars)   the step's losses and gradient norm, once counted

A callback whose class leaves a point out costs nothing there. One with a ``state_key`` has
its ``state_dict()`` written into the trainer's checkpoint under that key and handed back
through ``load_state_dict`` on resume, so what it gathers (a learning curve, say) continues
where it was. A callback that measures must leave weights and random streams as they were,
and one that draws random numbers must draw them from a stream it saves, or a resumed stage
differs from an uninterrupted one.
"""

from __future__ import annotations

from typing import ClassVar, Optional

#: the points of a step, in the order they are called
POINTS = ("before_backward", "after_backward", "after_update", "after_step")


class TrainerCallback:
    #: where its state lives in the trainer's checkpoint ("": it keeps none)
    state_key: ClassVar[str] = ""

    def before_backward(self, trainer, step: int) -> None:
        """Before step ``step`` computes its gradients (the ``.grad`` fields are free)."""

    def after_backward(self, trainer, step: int) -> None:
        """The step's gradients are in ``.grad`` (averaged over ranks), before clipping and the
        update: a callback may change them in place (a gradient projection)."""

    def after_update(self, trainer, step: int) -> None:
        """After the optimiser's update (before the weight average's)."""

    def after_step(self, trainer, step: int, scalars: dict) -> None:
        """After step ``step`` with its scalars (``loss``, ``loss_*``, ``grad_norm``)."""

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: Optional[dict]) -> None:
        """``state``: what ``state_dict`` returned when the checkpoint was written (None when
        the checkpoint holds none for this callback)."""

    @classmethod
    def overrides(cls, point: str) -> bool:
        return getattr(cls, point) is not getattr(TrainerCallback, point)


class CallbackList:
    """The callbacks grouped by point, each point's list without the callbacks that skip it."""

    def __init__(self, callbacks=()):
        self.callbacks = list(callbacks)
        bad = [type(c).__name__ for c in self.callbacks if not isinstance(c, TrainerCallback)]
        if bad:
            raise TypeError(f"StageTrainer: callbacks must be TrainerCallback objects, got {bad}")
        keys = [c.state_key for c in self.callbacks if c.state_key]
        if len(keys) != len(set(keys)):
            raise ValueError(f"StageTrainer: two callbacks keep their state under one key: {sorted(keys)}")
        self.at = {p: [c for c in self.callbacks if type(c).overrides(p)] for p in POINTS}

    def __bool__(self) -> bool:
        return bool(self.callbacks)

    def call(self, point: str, *args) -> None:
        for c in self.at[point]:
            getattr(c, point)(*args)

    def state_dict(self) -> dict:
        return {c.state_key: c.state_dict() for c in self.callbacks if c.state_key}

    def load_state_dict(self, state: dict, legacy: Optional[dict] = None) -> None:
        """``legacy``: a checkpoint's ``extra`` entry from before callbacks (the one stateful
        callback's state then)."""
        stateful = [c for c in self.callbacks if c.state_key]
        for c in stateful:
            own = state.get(c.state_key)
            if own is None and legacy is not None and len(stateful) == 1:
                own = legacy
            c.load_state_dict(own)


__all__ = ["TrainerCallback", "CallbackList", "POINTS"]

"""An exponential moving average of the trained weights (Polyak averaging).

Training at batch 4 on a few thousand samples leaves the last weights wherever the last
noisy steps took them; the average over the recent steps is a smoother point of the same
run, and diffusion-policy and LeRobot trainers evaluate it instead of the raw weights.
The average is kept in float32 beside the parameters it follows, is part of the trainer's
checkpoint (a resumed run averages the same steps), and is copied into the parameters
when a stage ends.

The decay warms up as ``min(decay, (1 + n) / (10 + n))`` after ``n`` updates, so the first
steps of a stage, far from where it ends, fade out quickly instead of lingering for
``1 / (1 - decay)`` steps.
"""

from __future__ import annotations

import contextlib
from typing import Iterator, Sequence

import torch
from torch import nn


class WeightAverage:
    """The moving average of ``params`` (the parameters a trainer optimises)."""

    def __init__(self, params: Sequence[nn.Parameter], decay: float):
        if not 0.0 < float(decay) < 1.0:
            raise ValueError(f"WeightAverage: decay must lie in (0, 1), got {decay!r}")
        self.params = list(params)
        if not self.params:
            raise ValueError("WeightAverage: no parameters to average")
        self.decay = float(decay)
        self.updates = 0
        self.shadow = [p.detach().float().clone() for p in self.params]

    def current_decay(self) -> float:
        return min(self.decay, (1.0 + self.updates) / (10.0 + self.updates))

    @torch.no_grad()
    def update(self) -> None:
        """Fold the parameters' present values in (call after each optimiser step)."""
        weight = 1.0 - self.current_decay()
        for avg, p in zip(self.shadow, self.params):
            avg.lerp_(p.detach().float(), weight)
        self.updates += 1

    @torch.no_grad()
    def copy_to_params(self) -> None:
        """Put the average into the parameters (the stage ends on it)."""
        for avg, p in zip(self.shadow, self.params):
            p.copy_(avg.to(p.dtype))

    @contextlib.contextmanager
    def applied(self) -> Iterator[None]:
        """Inside the block the parameters hold the average; afterwards their own values
        again (to evaluate the average mid-run without disturbing the training)."""
        saved = [p.detach().clone() for p in self.params]
        self.copy_to_params()
        try:
            yield
        finally:
            with torch.no_grad():
                for keep, p in zip(saved, self.params):
                    p.copy_(keep)

    def state_dict(self) -> dict:
        return dict(decay=self.decay, updates=self.updates, shadow=[t.clone() for t in self.shadow])

    def load_state_dict(self, state: dict) -> None:
        shadow = list(state["shadow"])
        if len(shadow) != len(self.params):
            raise ValueError(f"WeightAverage: the checkpoint averages {len(shadow)} parameters, "
                             f"this run trains {len(self.params)}")
        for i, (avg, p) in enumerate(zip(shadow, self.params)):
            if tuple(avg.shape) != tuple(p.shape):
                raise ValueError(f"WeightAverage: parameter {i} is {tuple(p.shape)} here, "
                                 f"{tuple(avg.shape)} in the checkpoint")
        self.decay = float(state["decay"])
        self.updates = int(state["updates"])
        self.shadow = [t.detach().float().clone() for t in shadow]

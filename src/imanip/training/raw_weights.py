"""The last step's weights of a stage that ends on their moving average.

Under ``train.ema_decay`` the trainer replaces the weights by their average when the stage
ends (:mod:`imanip.training.averaging`). :class:`RawWeights` keeps a copy of the weights the
last step left, so the raw model can be measured beside the averaged one afterwards.
"""

from __future__ import annotations

import contextlib
from typing import Iterator

import torch

from .callbacks import TrainerCallback


class RawWeights(TrainerCallback):
    def __init__(self, module):
        self.module = module
        self.kept = None

    def after_step(self, trainer, step: int, scalars: dict) -> None:
        # the last step: finish() copies the average in right after the callbacks ran
        if step == trainer.config.steps:
            self.kept = {n: p.detach().clone() for n, p in self.module.named_parameters()}

    @contextlib.contextmanager
    def applied(self) -> Iterator[None]:
        """Inside the block the module holds the raw weights; afterwards its own again."""
        if self.kept is None:
            raise RuntimeError("RawWeights: the stage has not reached its last step, no raw weights were kept")
        params = dict(self.module.named_parameters())
        own = {n: p.detach().clone() for n, p in params.items()}
        with torch.no_grad():
            for n, value in self.kept.items():
                params[n].copy_(value)
        try:
            yield
        finally:
            with torch.no_grad():
                for n, value in own.items():
                    params[n].copy_(value)


__all__ = ["RawWeights"]

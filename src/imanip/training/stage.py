"""One training stage assembled: batch source, losses, transforms, trainer.

The continual learner (each stage) and ``imanip train`` (which ``benchmarks/learning.py`` runs) build
their stage here, so one recipe means one stage wherever it runs: keyframe-balanced
batches of the skills' datasets (:class:`~imanip.data.batches.KeyframeBatches`, with the
budget's ``keyframe_share`` and ``arrival_radius``), the action loss with the
configuration's soft targets first, then whatever else the caller adds, and the batch
transforms the configuration asks for unless a list is given.
"""

from __future__ import annotations

from typing import Callable, Optional, Sequence

from ..data.batches import KeyframeBatches
from ..objectives.action_loss import KeyframeActionLoss
from .trainer import StageTrainer, TrainConfig


def build_stage(module, datasets: Sequence, config: TrainConfig, *, skill_ids: Optional[Sequence[int]] = None,
                balance: str = "keyframe", keyframe_share: Optional[float] = None,
                arrival_radius: Optional[float] = None,
                wrap_source: Optional[Callable] = None, extra_losses: Optional[Callable[[], Sequence]] = None,
                transforms: Optional[Sequence] = None, **trainer_options) -> StageTrainer:
    """A :class:`~imanip.training.trainer.StageTrainer` for ``module`` on ``datasets``.

    ``wrap_source(source)`` may replace the batch source (replay mixes its memory in);
    ``extra_losses()`` is called after it, for the losses that follow the action loss
    (distillation, EWC, a contrast); ``trainer_options`` go to the trainer (checkpoint,
    logger, tag, callbacks, lr_scales).
    """
    if not datasets:
        raise ValueError("build_stage: no datasets to train on")
    source = KeyframeBatches.from_datasets(list(datasets), seed=config.seed, balance=balance, skill_ids=skill_ids,
                                           keyframe_share=keyframe_share, arrival_radius=arrival_radius)
    if wrap_source is not None:
        source = wrap_source(source)
    losses = [KeyframeActionLoss(module, trans_sigma=config.trans_sigma, rot_sigma=config.rot_sigma)]
    if extra_losses is not None:
        losses += list(extra_losses())
    return StageTrainer(module, losses, source, config, transforms=transforms, **trainer_options)

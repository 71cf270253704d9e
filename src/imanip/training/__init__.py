"""Training one stage: batches from keyframe datasets, optimisation, checkpoints."""

from ..data.batches import KeyframeBatches, MixedBatches, to_policy_batch
from .callbacks import TrainerCallback
from .checkpoint import load_policy, save_policy
from .trainer import StageTrainer, TrainConfig, steps_to_plateau

__all__ = ["KeyframeBatches", "MixedBatches", "to_policy_batch", "StageTrainer", "TrainConfig", "save_policy", "load_policy", "steps_to_plateau", "TrainerCallback"]

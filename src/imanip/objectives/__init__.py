"""Training objectives for the voxel policy (TorchRL loss modules); the batch transforms
(SE(3), mirror) are :mod:`imanip.transforms`."""

from .action_loss import KeyframeActionLoss
from .instruction_contrast import InstructionContrastLoss, alternative_instructions

__all__ = ["InstructionContrastLoss", "KeyframeActionLoss", "alternative_instructions"]

"""Training objectives for the voxel policy (TorchRL loss modules) and batch augmentation."""

from .action_loss import KeyframeActionLoss
from .augmentation import SE3Augmentation, yaw_matrix
from .instruction_contrast import InstructionContrastLoss, alternative_instructions

__all__ = ["InstructionContrastLoss", "KeyframeActionLoss", "SE3Augmentation", "alternative_instructions", "yaw_matrix"]

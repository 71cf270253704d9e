"""Training objectives for the voxel policy (TorchRL loss modules) and batch augmentation."""

from .action_loss import KeyframeActionLoss
from .augmentation import SE3Augmentation, yaw_matrix

__all__ = ["KeyframeActionLoss", "SE3Augmentation", "yaw_matrix"]

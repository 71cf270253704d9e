"""Batch transforms: what changes a policy batch between the sampler and the loss (PerAct's
SE(3) motion, the left-right mirror, the colour swap), each owning its random stream (:class:`BatchTransform`)."""

from .base import BatchTransform, GeneratorState
from .colour_swap import ColourSwap
from .build import check_transforms, transforms_for
from .mirror import MirrorAugmentation
from .pose import yaw_matrix
from .se3 import SE3Augmentation

__all__ = ["BatchTransform", "ColourSwap", "GeneratorState", "MirrorAugmentation", "SE3Augmentation", "check_transforms",
           "transforms_for", "yaw_matrix"]

"""The transforms a training configuration asks for, in the order a stage applies them."""

from __future__ import annotations

from typing import Optional

import torch

from .base import BatchTransform
from .colour_swap import ColourSwap
from .mirror import MirrorAugmentation
from .se3 import SE3Augmentation

#: offsets of each transform's stream from the stage's (rank's) seed; +2 is dropout's
#: and the instruction contrast's own draws are apart from all of them
SE3_STREAM, MIRROR_STREAM, COLOUR_STREAM = 1, 3, 4


def transforms_for(config, bounds, voxel_size: int, proprio_dim: int, seed: int,
                   palette: Optional[dict] = None) -> list[BatchTransform]:
    """From a :class:`~imanip.training.trainer.TrainConfig` (``colour_swap``, ``augment``,
    ``mirror``, ``translation_fraction``, ``max_yaw_deg``, ``low_dim_position``): the colour
    swap and the mirror first (they read the instruction's words as recorded), then PerAct's
    SE(3) motion. ``palette`` (colour word -> albedo) is the colour swap's; None: the skill
    suite's (:attr:`~imanip.registry.SkillPackage.colors`)."""
    # A PerAct-style low_dim (4 values) holds no hand position to move.
    hand: Optional[tuple] = (config.low_dim_position
                             if config.low_dim_position and proprio_dim >= config.low_dim_position[1] else None)
    out: list[BatchTransform] = []
    if config.colour_swap > 0:
        if palette is None:
            from ..registry import skills

            palette = skills().colors
        if not palette:
            raise ValueError("colour_swap > 0 needs a palette: the skill suite declares no colors.COLORS "
                             "(colour word -> albedo); pass one to transforms_for")
        out.append(ColourSwap(palette, probability=config.colour_swap,
                              generator=torch.Generator().manual_seed(seed + COLOUR_STREAM)))
    if config.mirror > 0:
        out.append(MirrorAugmentation(bounds, voxel_size, probability=config.mirror, low_dim_position=hand,
                                      generator=torch.Generator().manual_seed(seed + MIRROR_STREAM)))
    if config.augment:
        out.append(SE3Augmentation(bounds, voxel_size, translation_fraction=config.translation_fraction,
                                   max_yaw_deg=config.max_yaw_deg, low_dim_position=hand,
                                   generator=torch.Generator().manual_seed(seed + SE3_STREAM)))
    return out


def check_transforms(owner: str, transforms) -> list[BatchTransform]:
    """``transforms`` as a list, each conforming to :class:`BatchTransform`, their state keys unique."""
    out = list(transforms)
    for t in out:
        if not isinstance(t, BatchTransform):
            missing = [m for m in ("__call__", "state_dict", "load_state_dict") if not callable(getattr(t, m, None))]
            missing += [] if isinstance(getattr(t, "state_key", None), str) else ["state_key"]
            raise TypeError(f"{owner}: the batch transform {type(t).__name__} lacks {missing} "
                            "(the BatchTransform contract, imanip.transforms)")
    keys = [t.state_key for t in out]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        raise ValueError(f"{owner}: batch transforms share the state key(s) {twice}; give each its own")
    return out

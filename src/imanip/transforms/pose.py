"""What the batch transforms share: the target pose of a keyframe batch and the
world-frame hand position inside ``low_dim`` that moves with the scene."""

from __future__ import annotations

from typing import Optional

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor

from ..models.rotation import bins_to_quaternion
from ..models.voxelizer import voxel_index_to_point


def yaw_matrix(angle: Tensor) -> Tensor:
    """(B,) radians -> (B, 3, 3) rotations about z."""
    c, s = torch.cos(angle), torch.sin(angle)
    zeros, ones = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack([c, -s, zeros, s, c, zeros, zeros, zeros, ones], dim=-1).reshape(-1, 3, 3)


def position_slice(owner: str, low_dim_position: Optional[tuple]) -> Optional[tuple]:
    """``(start, stop)`` of a world-frame xyz inside ``low_dim``, checked; None stays None."""
    if low_dim_position is None:
        return None
    start, stop = (int(i) for i in low_dim_position)
    if stop - start != 3 or start < 0:
        raise ValueError(f"{owner}: low_dim_position must span 3 values, got {low_dim_position!r}")
    return start, stop


def low_dim_with_position(owner: str, td: TensorDictBase, key: NestedKey, low_dim_position: tuple) -> Tensor:
    """The batch's ``low_dim``, checked to hold the ``(start, stop)`` slice."""
    if key not in td.keys(include_nested=True):
        raise ValueError(f"{owner}: low_dim_position is set but {key!r} is missing")
    low_dim = td.get(key)
    if low_dim.shape[-1] < low_dim_position[1]:
        raise ValueError(f"{owner}: {key!r} has {low_dim.shape[-1]} values, low_dim_position needs {low_dim_position[1]}")
    return low_dim


def target_pose(owner: str, td: TensorDictBase, action_key: tuple, bounds: Tensor, voxel_size: int,
                resolution: float) -> tuple[Tensor, Tensor]:
    """The batch's target position (B, 3) and wxyz quaternion (B, 4): the continuous ones
    where the batch has them, else the centres of ``trans_idx`` and ``rot_idx``."""
    keys = td.keys(include_nested=True)
    key = lambda name: (*action_key, name)  # noqa: E731
    if key("position") in keys:
        position = td.get(key("position")).to(torch.float32)
    elif key("trans_idx") in keys:
        position = voxel_index_to_point(td.get(key("trans_idx")), bounds, voxel_size)
    else:
        raise ValueError(f"{owner}: missing key {key('position')} (or {key('trans_idx')})")
    if key("quaternion") in keys:
        quaternion = td.get(key("quaternion")).to(torch.float32)
    elif key("rot_idx") in keys:
        quaternion = bins_to_quaternion(td.get(key("rot_idx")), resolution)
    else:
        raise ValueError(f"{owner}: missing key {key('quaternion')} (or {key('rot_idx')})")
    return position, quaternion

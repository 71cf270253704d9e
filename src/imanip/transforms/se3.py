"""PerAct's SE(3) augmentation of a keyframe batch.

Each sample gets its own rigid motion of the whole scene: a yaw rotation about the
vertical axis through the centre of the bounds, by a multiple of ``yaw_step_deg`` in
``[-max_yaw_deg, max_yaw_deg]``, then a translation drawn uniformly within
``+-translation_fraction`` of the bounds' size on each axis. The same motion moves the
points and the target keyframe (position and orientation), and the discrete targets
are recomputed. A motion that would carry the target position out of the bounds is
drawn again, up to ``max_tries`` times; a sample that still fails stays as it was.

The point positions and the action move; so does a world-frame end-effector position
inside ``low_dim`` when ``low_dim_position`` names its slice (the scene and the robot's
own sense of where its hand is must agree).
"""

from __future__ import annotations

import math
from typing import Optional

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor

from ..models.rotation import (
    DEFAULT_RESOLUTION,
    normalize_quaternion,
    quaternion_multiply,
    quaternion_to_bins,
    yaw_quaternion,
)
from ..models.voxelizer import BoundsLike, as_bounds, point_to_voxel_index, points_in_bounds
from .base import GeneratorState
from .pose import low_dim_with_position, position_slice, target_pose, yaw_matrix


class SE3Augmentation(GeneratorState):
    """Callable on a batch TensorDict (batch size (B,)); returns a new TensorDict.

    Args:
        bounds: scene bounds (xmin, ymin, zmin, xmax, ymax, zmax).
        voxel_size: V, to recompute ``trans_idx``.
        translation_fraction: half-range of the translation per axis, as a fraction of
            the bounds' size (PerAct: 0.125).
        max_yaw_deg, yaw_step_deg: the yaw range and its step (PerAct: 45, 5).
        max_tries: draws per sample before falling back to no motion.
        resolution: rotation bin size in degrees.
        generator: a ``torch.Generator`` for reproducible draws.
        low_dim_position: ``(start, stop)`` of a world-frame xyz inside ``low_dim_key``
            (``ManiSkillEnv``'s layout: ``(3, 6)``), moved with the scene; None: untouched.

    Reads ``points_key`` (B, ..., 3) and, for the target, ``("action", "position")`` and
    ``("action", "quaternion")`` where present, else the centres of
    ``("action", "trans_idx")`` and ``("action", "rot_idx")``; writes back the moved
    points, position, quaternion, ``trans_idx`` and ``rot_idx``.
    """

    state_key = "se3"

    def __init__(
        self,
        bounds: BoundsLike,
        voxel_size: int,
        *,
        translation_fraction: float = 0.125,
        max_yaw_deg: float = 45.0,
        yaw_step_deg: float = 5.0,
        max_tries: int = 10,
        resolution: float = DEFAULT_RESOLUTION,
        points_key: NestedKey = ("obs", "points"),
        action_key: NestedKey = "action",
        generator: Optional[torch.Generator] = None,
        low_dim_key: NestedKey = ("obs", "low_dim"),
        low_dim_position: Optional[tuple] = None,
    ):
        self.bounds = as_bounds(bounds)
        self.voxel_size = int(voxel_size)
        self.translation_fraction = float(translation_fraction)
        self.max_yaw_deg = float(max_yaw_deg)
        self.yaw_step_deg = float(yaw_step_deg)
        if self.yaw_step_deg <= 0 and self.max_yaw_deg > 0:
            raise ValueError(f"SE3Augmentation: yaw_step_deg must be > 0, got {yaw_step_deg}")
        self.max_tries = int(max_tries)
        self.resolution = resolution
        self.points_key = points_key
        self.action_key = action_key if isinstance(action_key, tuple) else (action_key,)
        self.generator = generator
        self.low_dim_key = low_dim_key
        self.low_dim_position = position_slice("SE3Augmentation", low_dim_position)

    def _akey(self, name: str) -> tuple:
        return (*self.action_key, name)

    def sample(self, batch: int) -> tuple[Tensor, Tensor]:
        """(B,) yaw in radians and (B, 3) translations in metres."""
        g = self.generator
        steps = int(math.floor(self.max_yaw_deg / self.yaw_step_deg + 1e-9)) if self.max_yaw_deg > 0 else 0
        k = torch.randint(-steps, steps + 1, (batch,), generator=g)
        yaw = torch.deg2rad(k.to(torch.float32) * self.yaw_step_deg)
        extent = self.bounds[3:] - self.bounds[:3]
        u = torch.rand(batch, 3, generator=g) * 2 - 1
        return yaw, u * self.translation_fraction * extent

    def _target_pose(self, td: TensorDictBase) -> tuple[Tensor, Tensor]:
        return target_pose("SE3Augmentation", td, self.action_key, self.bounds, self.voxel_size, self.resolution)

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        if self.points_key not in td.keys(include_nested=True):
            raise ValueError(f"SE3Augmentation: missing key {self.points_key!r}")
        points = td.get(self.points_key)
        if points.shape[-1] != 3 or points.dim() < 2:
            raise ValueError(f"SE3Augmentation: {self.points_key!r} must be (B, ..., 3), got {tuple(points.shape)}")
        position, quaternion = self._target_pose(td)
        b = points.shape[0]
        if position.shape != (b, 3) or quaternion.shape != (b, 4):
            raise ValueError(
                f"SE3Augmentation: target position/quaternion must be ({b}, 3)/({b}, 4), "
                f"got {tuple(position.shape)}/{tuple(quaternion.shape)}"
            )
        centre = ((self.bounds[:3] + self.bounds[3:]) / 2).to(points.device)

        yaw = torch.zeros(b)
        shift = torch.zeros(b, 3)
        pending = torch.ones(b, dtype=torch.bool)
        for _ in range(self.max_tries):
            if not bool(pending.any()):
                break
            idx = pending.nonzero().squeeze(-1)
            y, t = self.sample(len(idx))
            moved = torch.einsum("bij,bj->bi", yaw_matrix(y), position[idx].cpu() - centre.cpu()) + centre.cpu() + t
            ok = points_in_bounds(moved, self.bounds)
            yaw[idx[ok]], shift[idx[ok]] = y[ok], t[ok]
            pending[idx[ok]] = False
        device = points.device
        # Samples still pending keep their inputs exactly (not a recomputed identity).
        applied = (~pending).to(device)
        rot = yaw_matrix(yaw).to(device=device, dtype=torch.float32)
        shift = shift.to(device)
        flat = points.reshape(b, -1, 3).to(torch.float32)
        moved_points = torch.einsum("bij,bnj->bni", rot, flat - centre) + centre + shift[:, None, :]
        moved_points = torch.where(applied[:, None, None], moved_points, flat)
        position = position.to(device)
        new_position = torch.einsum("bij,bj->bi", rot, position - centre) + centre + shift
        new_position = torch.where(applied[:, None], new_position, position)
        quaternion = normalize_quaternion(quaternion.to(device))
        new_quaternion = normalize_quaternion(quaternion_multiply(yaw_quaternion(yaw).to(device), quaternion))
        new_quaternion = torch.where(applied[:, None], new_quaternion, quaternion)

        out = td.copy()
        out.set(self.points_key, moved_points.reshape(points.shape).to(points.dtype))
        out.set(self._akey("position"), new_position)
        out.set(self._akey("quaternion"), new_quaternion)
        out.set(self._akey("trans_idx"), point_to_voxel_index(new_position, self.bounds, self.voxel_size))
        out.set(self._akey("rot_idx"), quaternion_to_bins(new_quaternion, self.resolution))
        if self.low_dim_position is not None:
            low_dim = low_dim_with_position("SE3Augmentation", td, self.low_dim_key, self.low_dim_position)
            start, stop = self.low_dim_position
            hand = low_dim[:, start:stop].to(torch.float32)
            moved_hand = torch.einsum("bij,bj->bi", rot, hand - centre) + centre + shift
            new_low_dim = low_dim.clone()
            new_low_dim[:, start:stop] = torch.where(applied[:, None], moved_hand, hand).to(low_dim.dtype)
            out.set(self.low_dim_key, new_low_dim)
        return out

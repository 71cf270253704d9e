"""Keyframe actions <-> the policy's discrete targets.

A keyframe action is a world-frame gripper pose, a gripper state and a collision flag.
The policy predicts it as four classification problems, and the loss reads its targets
from these keys of the batch:

=========================  ==========  =====================================================
key                        shape       meaning
=========================  ==========  =====================================================
``("action", "trans_idx")``  (B, 3) int  voxel (i, j, k) holding the target position
``("action", "rot_idx")``    (B, 3) int  Euler-xyz bins of the target orientation
``("action", "grip")``       (B,) int    1 = gripper open, 0 = closed
``("action", "collision")``  (B,) int    1 = ignore collisions while moving there, 0 = avoid
=========================  ==========  =====================================================

The continuous pose, where a dataset has it, goes beside them as
``("action", "position")`` (B, 3) and ``("action", "quaternion")`` (B, 4, wxyz): the
SE(3) augmentation transforms those and recomputes the indices (without them it falls
back to the voxel and bin centres).
"""

from __future__ import annotations

from typing import Optional

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor

from .rotation import DEFAULT_RESOLUTION, bins_to_quaternion, normalize_quaternion, quaternion_to_bins
from .voxelizer import BoundsLike, argmax_voxel, bounds_tuple, gather_voxels, point_to_voxel_index, voxel_index_to_point

Q_KEYS = {"trans": ("q", "trans"), "rot": ("q", "rot"), "grip": ("q", "grip"), "collision": ("q", "collision")}
OFFSET_KEY = ("q", "offset")


def encode_keyframe_action(
    position: Tensor,
    quaternion: Tensor,
    gripper_open: Tensor,
    ignore_collision: Tensor,
    bounds: BoundsLike,
    voxel_size: int,
    resolution: float = DEFAULT_RESOLUTION,
) -> TensorDict:
    """Continuous keyframes (B, ...) -> the ``action`` sub-TensorDict of the table above.

    Positions outside the bounds are clamped to the border voxel.
    """
    if position.dim() != 2 or position.shape[-1] != 3:
        raise ValueError(f"encode_keyframe_action: position must be (B, 3), got {tuple(position.shape)}")
    b = position.shape[0]
    if quaternion.shape != (b, 4):
        raise ValueError(f"encode_keyframe_action: quaternion must be ({b}, 4), got {tuple(quaternion.shape)}")
    gripper_open = torch.as_tensor(gripper_open).reshape(-1)
    ignore_collision = torch.as_tensor(ignore_collision).reshape(-1)
    for name, t in (("gripper_open", gripper_open), ("ignore_collision", ignore_collision)):
        if t.shape != (b,):
            raise ValueError(f"encode_keyframe_action: {name} must have {b} values, got {tuple(t.shape)}")
    quaternion = normalize_quaternion(quaternion.to(torch.float32))
    return TensorDict(
        {
            "trans_idx": point_to_voxel_index(position, bounds, voxel_size),
            "rot_idx": quaternion_to_bins(quaternion, resolution),
            "grip": (gripper_open > 0.5).to(torch.int64) if gripper_open.is_floating_point() else gripper_open.long(),
            "collision": (ignore_collision > 0.5).to(torch.int64)
            if ignore_collision.is_floating_point()
            else ignore_collision.long(),
            "position": position.to(torch.float32),
            "quaternion": quaternion,
        },
        batch_size=[b],
    )


def decode_action(
    td: TensorDictBase,
    bounds: BoundsLike,
    resolution: float = DEFAULT_RESOLUTION,
    q_keys: Optional[dict] = None,
    trans_idx: Optional[Tensor] = None,
) -> TensorDict:
    """The policy's logits in ``td`` -> a new TensorDict of greedy keyframe actions.

    Reads ``("q", "trans")`` (B, V, V, V), ``("q", "rot")`` (B, 3, bins), ``("q", "grip")``
    and ``("q", "collision")`` (B, 2), and returns ``position`` (B, 3, the argmax voxel's
    centre, moved by the predicted sub-voxel offset when ``("q", "offset")`` is present),
    ``quaternion`` (B, 4, wxyz), ``gripper_open`` (B,) bool,
    ``ignore_collision`` (B,) bool, plus the argmax ``trans_idx`` and ``rot_idx``.
    ``trans_idx`` (B, 3) decodes those voxels instead of the argmax (ranked alternatives).
    It writes nothing into ``td`` (a training batch keeps its targets under
    ``"action"``); ``as_env_action`` packs the result for the environment.
    """
    keys = dict(Q_KEYS, **(q_keys or {}))
    offset_key = keys.pop("offset", OFFSET_KEY)
    for name, key in keys.items():
        if key not in td.keys(include_nested=True):
            raise ValueError(f"decode_action: missing key {key} (the policy's {name} logits)")
    if td.get(keys["trans"]).dim() == 3:
        # One environment step without a batch dimension.
        present = [offset_key] if offset_key in td.keys(include_nested=True) else []
        single = td.select(*keys.values(), *present).unsqueeze(0)
        chosen = None if trans_idx is None else trans_idx.reshape(1, 3)
        return decode_action(single, bounds, resolution, q_keys, chosen)[0]
    trans = td.get(keys["trans"])
    if trans.dim() != 4 or not (trans.shape[1] == trans.shape[2] == trans.shape[3]):
        raise ValueError(f"decode_action: {keys['trans']} must be (B, V, V, V), got {tuple(trans.shape)}")
    b, v = trans.shape[0], trans.shape[1]
    if trans_idx is None:
        trans_idx = argmax_voxel(trans)
    elif trans_idx.shape != (b, 3):
        raise ValueError(f"decode_action: trans_idx must be ({b}, 3), got {tuple(trans_idx.shape)}")
    else:
        trans_idx = trans_idx.long().clamp(0, v - 1)
    rot = td.get(keys["rot"])
    if rot.dim() != 3 or rot.shape[:2] != (b, 3):
        raise ValueError(f"decode_action: {keys['rot']} must be ({b}, 3, bins), got {tuple(rot.shape)}")
    rot_idx = rot.argmax(dim=-1)
    grip = td.get(keys["grip"])
    collision = td.get(keys["collision"])
    for key, t in ((keys["grip"], grip), (keys["collision"], collision)):
        if t.shape != (b, 2):
            raise ValueError(f"decode_action: {key} must be ({b}, 2), got {tuple(t.shape)}")
    position = voxel_index_to_point(trans_idx, bounds, v)
    if offset_key in td.keys(include_nested=True):
        offset = gather_voxels(td.get(offset_key).float(), trans_idx).clamp(-0.5, 0.5)
        b6 = torch.tensor(bounds_tuple(bounds), dtype=torch.float32, device=offset.device)
        position = position + offset * (b6[3:] - b6[:3]) / v
    return TensorDict(
        {
            "position": position,
            "quaternion": bins_to_quaternion(rot_idx, resolution),
            "gripper_open": grip.argmax(dim=-1) == 1,
            "ignore_collision": collision.argmax(dim=-1) == 1,
            "trans_idx": trans_idx,
            "rot_idx": rot_idx,
        },
        batch_size=[b],
        device=trans.device,
    )


def as_env_action(decoded: TensorDictBase) -> Tensor:
    """Decoded actions -> (B, 9) ``[x, y, z, qw, qx, qy, qz, gripper_open, ignore_collision]``,
    the keyframe action vector of :class:`imanip.envs.ManiSkillEnv`."""
    return torch.cat(
        [
            decoded["position"],
            decoded["quaternion"],
            decoded["gripper_open"].to(torch.float32).unsqueeze(-1),
            decoded["ignore_collision"].to(torch.float32).unsqueeze(-1),
        ],
        dim=-1,
    )

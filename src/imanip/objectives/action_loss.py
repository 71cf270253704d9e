"""The keyframe action loss (PerAct's, iManip's L_act): cross-entropy on the four heads,
plus an L1 term on the sub-voxel offset when the actor predicts one."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase, dispatch
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from ..models.policy import VoxelPolicyModule
from ..models.voxelizer import flat_voxel_index, gather_voxels, voxel_offset
from .soft_targets import check_sigma, circular_bin_target, voxel_target


class KeyframeActionLoss(LossModule):
    """Cross-entropy on translation, rotation, gripper and collision logits.

    Runs the actor (e.g. :class:`~imanip.models.VoxelPolicyModule`) on the batch and
    compares its logits with the targets (key names in ``_AcceptedKeys``, settable
    with ``set_keys``):

    * ``("action", "trans_idx")`` (B, 3) voxel index, against ``("q", "trans")``
      (B, V, V, V) taken as one V^3-way classification;
    * ``("action", "rot_idx")`` (B, 3) Euler bins, against ``("q", "rot")`` (B, 3, bins):
      one classification per axis, the three losses summed as in PerAct;
    * ``("action", "grip")`` (B,) 1 = open, against ``("q", "grip")`` (B, 2);
    * ``("action", "collision")`` (B,) 1 = ignore collisions, against
      ``("q", "collision")`` (B, 2);
    * if the actor writes ``("q", "offset")`` (B, 3, V, V, V) and the batch carries the
      continuous ``("action", "position")``: L1 between the offset read at the target
      voxel and where the position lies inside that voxel (voxel units). ``loss_offset``
      is zero for actors without an offset head.

    Returns ``loss_trans``, ``loss_rot``, ``loss_grip``, ``loss_collision`` (each
    weighted, PerAct's weights are all 1.0; their sum is the total loss), and detached
    metrics: ``acc_trans``, ``acc_rot`` (all three bins right), ``acc_rot_axis``,
    ``acc_grip``, ``acc_collision``. With ``reduction="none"`` the losses are per
    sample (B,), e.g. to rank demonstrations by their action loss.

    ``trans_sigma`` (voxels) and ``rot_sigma`` (bins) > 0 replace the one-hot targets of
    the translation and rotation heads by Gaussians around the label
    (:mod:`imanip.objectives.soft_targets`); the losses are then cross-entropies against
    those distributions (their floor is the target's entropy, not 0). 0, the default,
    is PerAct's one-hot loss.

    The actor is used as it is (not copied into functional parameters), so it can
    grow (``extend``, ``add_prompts``) and be frozen group by group after the loss was
    built.
    """

    @dataclass
    class _AcceptedKeys:
        trans_logits: NestedKey = ("q", "trans")
        rot_logits: NestedKey = ("q", "rot")
        grip_logits: NestedKey = ("q", "grip")
        collision_logits: NestedKey = ("q", "collision")
        offset: NestedKey = ("q", "offset")
        position: NestedKey = ("action", "position")
        trans_idx: NestedKey = ("action", "trans_idx")
        rot_idx: NestedKey = ("action", "rot_idx")
        grip: NestedKey = ("action", "grip")
        collision: NestedKey = ("action", "collision")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = [
        "loss_trans",
        "loss_rot",
        "loss_grip",
        "loss_collision",
        "loss_offset",
        "acc_trans",
        "acc_rot",
        "acc_rot_axis",
        "acc_grip",
        "acc_collision",
    ]

    actor_network: TensorDictModuleBase

    def __init__(
        self,
        actor_network: TensorDictModuleBase,
        *,
        trans_weight: float = 1.0,
        rot_weight: float = 1.0,
        grip_weight: float = 1.0,
        collision_weight: float = 1.0,
        offset_weight: float = 1.0,
        bounds=None,
        reduction: Optional[str] = None,
        trans_sigma: float = 0.0,
        rot_sigma: float = 0.0,
    ):
        reduction = "mean" if reduction is None else reduction
        if reduction not in ("mean", "sum", "none"):
            raise ValueError(f"KeyframeActionLoss: reduction must be 'mean', 'sum' or 'none', got {reduction!r}")
        trans_sigma = check_sigma(trans_sigma, "KeyframeActionLoss: trans_sigma")
        rot_sigma = check_sigma(rot_sigma, "KeyframeActionLoss: rot_sigma")
        super().__init__()
        self.actor_network = actor_network
        self.trans_sigma, self.rot_sigma = trans_sigma, rot_sigma
        self.weights = {"trans": trans_weight, "rot": rot_weight, "grip": grip_weight, "collision": collision_weight,
                        "offset": offset_weight}
        if bounds is None:
            config = getattr(getattr(actor_network, "policy", None), "config", None)
            bounds = getattr(config, "scene_bounds", None)
        self.bounds = bounds
        self.reduction = reduction
        self._in_keys = None

    @property
    def functional(self) -> bool:
        return False

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self):
        if self._in_keys is None:
            k = self.tensor_keys
            keys = [*getattr(self.actor_network, "in_keys", []), k.trans_idx, k.rot_idx, k.grip, k.collision]
            self._in_keys = list(dict.fromkeys(keys))
        return self._in_keys

    @in_keys.setter
    def in_keys(self, values):
        self._in_keys = values

    def set_keys(self, **kwargs) -> None:
        super().set_keys(**kwargs)
        self._in_keys = None
        # the policy's teacher forcing reads the same target voxel the loss compares against
        if isinstance(getattr(self, "actor_network", None), VoxelPolicyModule):  # None during LossModule.__init__
            self.actor_network.teacher_key = self.tensor_keys.trans_idx

    def _target(self, td: TensorDictBase, key, shape) -> torch.Tensor:
        if key not in td.keys(include_nested=True):
            raise ValueError(f"KeyframeActionLoss: missing target key {key!r}")
        t = td.get(key)
        if t.is_floating_point():
            t = t.round()
        t = t.to(torch.int64)
        if tuple(t.shape) != tuple(shape):
            # Accept a trailing singleton (B, 1) for the binary targets.
            if t.dim() == len(shape) + 1 and t.shape[-1] == 1 and tuple(t.shape[:-1]) == tuple(shape):
                t = t.squeeze(-1)
            else:
                raise ValueError(f"KeyframeActionLoss: target {key!r} must be {tuple(shape)}, got {tuple(t.shape)}")
        return t

    def _logits(self, td: TensorDictBase, key) -> torch.Tensor:
        if key not in td.keys(include_nested=True):
            raise ValueError(f"KeyframeActionLoss: the actor did not write {key!r}")
        return td.get(key)

    def _reduce(self, loss: torch.Tensor) -> torch.Tensor:
        if self.reduction == "mean":
            return loss.mean()
        if self.reduction == "sum":
            return loss.sum()
        return loss

    def _offset_loss(self, td: TensorDictBase, trans_idx: torch.Tensor, v: int) -> torch.Tensor:
        k = self.tensor_keys
        if k.position not in td.keys(include_nested=True):
            raise ValueError(f"KeyframeActionLoss: the actor predicts offsets, the batch lacks {k.position!r}")
        if self.bounds is None:
            raise ValueError("KeyframeActionLoss: offsets need the scene bounds (pass bounds=...)")
        offset = td.get(k.offset)
        if offset.shape != (trans_idx.shape[0], 3, v, v, v):
            raise ValueError(f"KeyframeActionLoss: {k.offset!r} must be (B, 3, {v}, {v}, {v}), got {tuple(offset.shape)}")
        target = voxel_offset(td.get(k.position).float(), trans_idx, self.bounds, v)
        return (gather_voxels(offset.float(), trans_idx) - target).abs().sum(-1)

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self.tensor_keys
        # The actor writes its logits into the batch itself, so that losses summed after
        # this one (distillation, LwF) read the same forward pass instead of running another.
        td = self.actor_network(tensordict)

        trans = self._logits(td, k.trans_logits)
        b = trans.shape[0]
        if trans.dim() != 4:
            raise ValueError(f"KeyframeActionLoss: {k.trans_logits!r} must be (B, V, V, V), got {tuple(trans.shape)}")
        v = trans.shape[1]
        rot = self._logits(td, k.rot_logits)
        grip = self._logits(td, k.grip_logits)
        collision = self._logits(td, k.collision_logits)

        trans_idx = self._target(td, k.trans_idx, (b, 3))
        rot_idx = self._target(td, k.rot_idx, (b, 3))
        grip_t = self._target(td, k.grip, (b,))
        coll_t = self._target(td, k.collision, (b,))
        if bool(((trans_idx < 0) | (trans_idx >= v)).any()):
            raise ValueError(f"KeyframeActionLoss: {k.trans_idx!r} has indices outside [0, {v})")
        if bool(((rot_idx < 0) | (rot_idx >= rot.shape[-1])).any()):
            raise ValueError(f"KeyframeActionLoss: {k.rot_idx!r} has bins outside [0, {rot.shape[-1]})")

        trans_flat = trans.reshape(b, -1).float()
        trans_target = flat_voxel_index(trans_idx, v)
        if self.trans_sigma > 0:
            loss_trans = F.cross_entropy(trans_flat, voxel_target(trans_idx, v, self.trans_sigma), reduction="none")
        else:
            loss_trans = F.cross_entropy(trans_flat, trans_target, reduction="none")
        rot = rot.float()
        bins = rot.shape[-1]
        if self.rot_sigma > 0:
            rot_target = circular_bin_target(rot_idx.reshape(-1), bins, self.rot_sigma)
        else:
            rot_target = rot_idx.reshape(-1)
        loss_rot = F.cross_entropy(rot.reshape(b * 3, -1), rot_target, reduction="none").view(b, 3).sum(-1)
        loss_grip = F.cross_entropy(grip.float(), grip_t, reduction="none")
        loss_coll = F.cross_entropy(collision.float(), coll_t, reduction="none")
        loss_offset = self._offset_loss(td, trans_idx, v) if k.offset in td.keys(include_nested=True) else trans_flat.new_zeros(b)

        with torch.no_grad():
            rot_hit = rot.argmax(-1) == rot_idx
            metrics = {
                "acc_trans": (trans_flat.argmax(-1) == trans_target).float(),
                "acc_rot": rot_hit.all(-1).float(),
                "acc_rot_axis": rot_hit.float().mean(-1),
                "acc_grip": (grip.argmax(-1) == grip_t).float(),
                "acc_collision": (collision.argmax(-1) == coll_t).float(),
            }
        w = self.weights
        out = {
            "loss_trans": self._reduce(w["trans"] * loss_trans),
            "loss_rot": self._reduce(w["rot"] * loss_rot),
            "loss_grip": self._reduce(w["grip"] * loss_grip),
            "loss_collision": self._reduce(w["collision"] * loss_coll),
            "loss_offset": self._reduce(w["offset"] * loss_offset),
        }
        for name, value in metrics.items():
            out[name] = value if self.reduction == "none" else value.mean()
        return TensorDict(out, batch_size=[b] if self.reduction == "none" else [])

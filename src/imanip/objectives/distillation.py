"""Distillation from the frozen previous model (iManip's L_dis).

On each batch the teacher scores the demonstrations' ground-truth actions; the student
is pulled towards the teacher's probabilities of those actions: squared error for the
translation and rotation heads, absolute error for the gripper and collision heads
(and for the sub-voxel offset at the ground-truth voxel, where both models predict one).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from ..models.voxelizer import gather_voxels


@dataclass
class TargetKeys:
    """Where a batch holds the demonstrated action (the keys the teacher losses read)."""

    trans_idx: NestedKey = ("action", "trans_idx")
    rot_idx: NestedKey = ("action", "rot_idx")
    grip: NestedKey = ("action", "grip")
    collision: NestedKey = ("action", "collision")


def gt_probabilities(td: TensorDictBase, prefix: str, keys: TargetKeys = TargetKeys()) -> dict[str, torch.Tensor]:
    """Softmax probability of the ground-truth action under each head, per sample."""

    trans = td.get((prefix, "trans"))
    b = trans.shape[0]
    probs = torch.softmax(trans.reshape(b, -1).float(), dim=-1).reshape(b, 1, *trans.shape[1:])
    p_trans = gather_voxels(probs, td.get(keys.trans_idx).long())[:, 0]
    rot = torch.softmax(td.get((prefix, "rot")).float(), dim=-1)
    p_rot = rot.gather(2, td.get(keys.rot_idx).long()[..., None]).squeeze(-1)  # (B, 3)
    out = {"trans": p_trans, "rot": p_rot}
    for head, key in (("grip", keys.grip), ("collision", keys.collision)):
        p = torch.softmax(td.get((prefix, head)).float(), dim=-1)
        out[head] = p.gather(1, td.get(key).long().reshape(b, 1)).squeeze(1)
    return out


class TeacherLoss(LossModule):
    """A loss comparing a student's outputs with a frozen teacher's on the same batch.

    The keys it reads are declared (``_AcceptedKeys``, changed with ``set_keys``); with a
    ``student`` it runs the student itself when no earlier loss has written the student's
    outputs, so it works before or after the action loss.
    """

    @dataclass
    class _AcceptedKeys(TargetKeys):
        student: NestedKey = "q"
        teacher: NestedKey = "teacher_q"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, teacher, weight: float, student=None, skill_ids=None):
        super().__init__()
        self.teacher = teacher
        self.weight = float(weight)
        #: when given, only samples of these skills (``skill_id``) are compared
        self.skill_ids = None if skill_ids is None else sorted(int(i) for i in skill_ids)
        # Not a submodule: the student's parameters belong to the policy being trained.
        self._student = [student]
        self.set_keys(teacher=teacher.q_keys["trans"][0])
        if self.tensor_keys.teacher == self.tensor_keys.student:
            raise ValueError(f"{type(self).__name__}: the teacher must write under another prefix than the student")
        for p in self.teacher.parameters():
            p.requires_grad_(False)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def rows(self, td: TensorDictBase):
        """(B,) float weights of the samples the loss compares (1 for each, 0 for samples of
        other skills than ``skill_ids``), or None when every sample counts."""
        if self.skill_ids is None:
            return None
        if "skill_id" not in td.keys():
            raise ValueError(f"{type(self).__name__}: restricted to skills {self.skill_ids}, but the batch has no 'skill_id'")
        sid = td.get("skill_id").reshape(-1).long()
        return torch.isin(sid, torch.tensor(self.skill_ids, dtype=torch.long)).float()

    def _outputs(self, td: TensorDictBase) -> tuple[str, str]:
        s, t = self.tensor_keys.student, self.tensor_keys.teacher
        if (s, "trans") not in td.keys(include_nested=True):
            if self._student[0] is None:
                raise ValueError(f"{type(self).__name__}: the batch has no student outputs under {s!r}; "
                                 "give the loss the student, or run the action loss first")
            self._student[0](td)
        self.teacher.eval()
        with torch.no_grad():
            self.teacher(td)
        return s, t


class DistillationLoss(TeacherLoss):
    """``loss_distill = weight * (MSE_trans + MSE_rot + L1_grip + L1_collision [+ L1_offset])``."""

    def __init__(self, teacher, weight: float = 0.01, student=None, skill_ids=None):
        super().__init__(teacher, weight, student, skill_ids)

    def forward(self, td: TensorDictBase) -> TensorDict:
        s, t = self._outputs(td)
        keys = self.tensor_keys
        old = gt_probabilities(td, t, keys)
        new = gt_probabilities(td, s, keys)
        rows = self.rows(td)

        def mean(x):  # over the compared samples (and any trailing axes)
            x = x.reshape(x.shape[0], -1).mean(dim=1)
            return x.mean() if rows is None else (x * rows).sum() / rows.sum().clamp(min=1.0)

        loss = (
            mean((old["trans"] - new["trans"]) ** 2)
            + mean((old["rot"] - new["rot"]) ** 2)
            + mean(torch.abs(old["grip"] - new["grip"]))
            + mean(torch.abs(old["collision"] - new["collision"]))
        )
        present = td.keys(include_nested=True)
        if (t, "offset") in present and (s, "offset") in present:
            idx = td.get(keys.trans_idx).long()
            old_off = gather_voxels(td.get((t, "offset")).float(), idx)
            new_off = gather_voxels(td.get((s, "offset")).float(), idx)
            loss = loss + mean(torch.abs(old_off - new_off))
        return TensorDict({"loss_distill": self.weight * loss}, [])

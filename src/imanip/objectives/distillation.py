"""Distillation from the frozen previous model (iManip's L_dis).

On each batch the teacher scores the demonstrations' ground-truth actions; the student
is pulled towards the teacher's probabilities of those actions: squared error for the
translation and rotation heads, absolute error for the gripper and collision heads
(and for the sub-voxel offset at the ground-truth voxel, where both models predict one).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import LossModule


def gt_probabilities(td: TensorDictBase, prefix: str) -> dict[str, torch.Tensor]:
    """Softmax probability of the ground-truth action under each head, per sample."""
    trans = td.get((prefix, "trans"))
    b, v = trans.shape[0], trans.shape[1]
    idx = td.get(("action", "trans_idx")).long()
    flat = (idx[:, 0] * v + idx[:, 1]) * v + idx[:, 2]
    p_trans = torch.softmax(trans.reshape(b, -1).float(), dim=-1).gather(1, flat[:, None]).squeeze(1)
    rot = torch.softmax(td.get((prefix, "rot")).float(), dim=-1)
    p_rot = rot.gather(2, td.get(("action", "rot_idx")).long()[..., None]).squeeze(-1)  # (B, 3)
    out = {"trans": p_trans, "rot": p_rot}
    for head, key in (("grip", "grip"), ("collision", "collision")):
        p = torch.softmax(td.get((prefix, head)).float(), dim=-1)
        out[head] = p.gather(1, td.get(("action", key)).long().reshape(b, 1)).squeeze(1)
    return out


class DistillationLoss(LossModule):
    """``loss_distill = weight * (MSE_trans + MSE_rot + L1_grip + L1_collision)``.

    Call after the action loss (which writes the student's logits under ``("q", ...)``).
    """

    def __init__(self, teacher, weight: float = 0.01, student_prefix: str = "q"):
        super().__init__()
        self.teacher = teacher
        self.teacher_prefix = teacher.q_keys["trans"][0]
        if self.teacher_prefix == student_prefix:
            raise ValueError("DistillationLoss: the teacher must write under another prefix than the student")
        self.weight = float(weight)
        self.student_prefix = student_prefix
        for p in self.teacher.parameters():
            p.requires_grad_(False)

    def forward(self, td: TensorDictBase) -> TensorDict:
        if (self.student_prefix, "trans") not in td.keys(include_nested=True):
            raise ValueError("DistillationLoss: run the action loss (the student) on the batch first")
        self.teacher.eval()
        with torch.no_grad():
            self.teacher(td)
        old = gt_probabilities(td, self.teacher_prefix)
        new = gt_probabilities(td, self.student_prefix)
        loss = (
            torch.mean((old["trans"] - new["trans"]) ** 2)
            + torch.mean((old["rot"] - new["rot"]) ** 2)
            + torch.mean(torch.abs(old["grip"] - new["grip"]))
            + torch.mean(torch.abs(old["collision"] - new["collision"]))
        )
        keys = td.keys(include_nested=True)
        if (self.teacher_prefix, "offset") in keys and (self.student_prefix, "offset") in keys:
            from ..models.voxelizer import gather_voxels

            idx = td.get(("action", "trans_idx")).long()
            old_off = gather_voxels(td.get((self.teacher_prefix, "offset")).float(), idx)
            new_off = gather_voxels(td.get((self.student_prefix, "offset")).float(), idx)
            loss = loss + torch.mean(torch.abs(old_off - new_off))
        return TensorDict({"loss_distill": self.weight * loss}, [])

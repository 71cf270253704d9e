"""Learning without Forgetting: KL from the teacher's softened outputs to the student's."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase

from .distillation import TeacherLoss


class LwFLoss(TeacherLoss):
    """``loss_lwf = weight * sum over heads of KL(teacher || student)`` at ``temperature``."""

    def __init__(self, teacher, weight: float = 1.0, temperature: float = 2.0, student=None, skill_ids=None):
        super().__init__(teacher, weight, student, skill_ids)
        self.temperature = float(temperature)

    def _kl(self, student: torch.Tensor, teacher: torch.Tensor, rows) -> torch.Tensor:
        """KL per sample of (B, K, C) logits, summed over the K distributions, averaged over
        the compared samples."""
        t = self.temperature
        log_p = F.log_softmax(student.float() / t, dim=-1)
        q = F.softmax(teacher.float() / t, dim=-1)
        per = F.kl_div(log_p, q, reduction="none").sum(dim=(1, 2)) * t * t
        return per.mean() if rows is None else (per * rows).sum() / rows.sum().clamp(min=1.0)

    def forward(self, td: TensorDictBase) -> TensorDict:
        s, t = self._outputs(td)
        b = td.batch_size[0]
        rows = self.rows(td)
        loss = self._kl(td.get((s, "trans")).reshape(b, 1, -1), td.get((t, "trans")).reshape(b, 1, -1), rows)
        loss = loss + self._kl(td.get((s, "rot")).reshape(b, 3, -1), td.get((t, "rot")).reshape(b, 3, -1), rows)
        for head in ("grip", "collision"):
            loss = loss + self._kl(td.get((s, head)).reshape(b, 1, -1), td.get((t, head)).reshape(b, 1, -1), rows)
        return TensorDict({"loss_lwf": self.weight * loss}, [])

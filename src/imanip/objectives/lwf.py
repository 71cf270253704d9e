"""Learning without Forgetting: KL from the teacher's softened outputs to the student's."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase

from .distillation import TeacherLoss


class LwFLoss(TeacherLoss):
    """``loss_lwf = weight * sum over heads of KL(teacher || student)`` at ``temperature``."""

    def __init__(self, teacher, weight: float = 1.0, temperature: float = 2.0, student=None):
        super().__init__(teacher, weight, student)
        self.temperature = float(temperature)

    def _kl(self, student: torch.Tensor, teacher: torch.Tensor) -> torch.Tensor:
        t = self.temperature
        log_p = F.log_softmax(student.float() / t, dim=-1)
        q = F.softmax(teacher.float() / t, dim=-1)
        return F.kl_div(log_p, q, reduction="batchmean") * t * t

    def forward(self, td: TensorDictBase) -> TensorDict:
        s, t = self._outputs(td)
        b = td.batch_size[0]
        loss = self._kl(td.get((s, "trans")).reshape(b, -1), td.get((t, "trans")).reshape(b, -1))
        loss = loss + self._kl(td.get((s, "rot")).reshape(b * 3, -1), td.get((t, "rot")).reshape(b * 3, -1)) * 3
        for head in ("grip", "collision"):
            loss = loss + self._kl(td.get((s, head)), td.get((t, head)))
        return TensorDict({"loss_lwf": self.weight * loss}, [])

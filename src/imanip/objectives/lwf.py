"""Learning without Forgetting: KL from the teacher's softened outputs to the student's."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import LossModule


class LwFLoss(LossModule):
    def __init__(self, teacher, weight: float = 1.0, temperature: float = 2.0, student_prefix: str = "q"):
        super().__init__()
        self.teacher = teacher
        self.teacher_prefix = teacher.q_keys["trans"][0]
        self.weight = float(weight)
        self.temperature = float(temperature)
        self.student_prefix = student_prefix
        for p in self.teacher.parameters():
            p.requires_grad_(False)

    def _kl(self, student: torch.Tensor, teacher: torch.Tensor) -> torch.Tensor:
        t = self.temperature
        log_p = F.log_softmax(student.float() / t, dim=-1)
        q = F.softmax(teacher.float() / t, dim=-1)
        return F.kl_div(log_p, q, reduction="batchmean") * t * t

    def forward(self, td: TensorDictBase) -> TensorDict:
        if (self.student_prefix, "trans") not in td.keys(include_nested=True):
            raise ValueError("LwFLoss: run the action loss (the student) on the batch first")
        self.teacher.eval()
        with torch.no_grad():
            self.teacher(td)
        b = td.batch_size[0]
        s, t = self.student_prefix, self.teacher_prefix
        loss = self._kl(td.get((s, "trans")).reshape(b, -1), td.get((t, "trans")).reshape(b, -1))
        loss = loss + self._kl(td.get((s, "rot")).reshape(b * 3, -1), td.get((t, "rot")).reshape(b * 3, -1)) * 3
        for head in ("grip", "collision"):
            loss = loss + self._kl(td.get((s, head)), td.get((t, head)))
        return TensorDict({"loss_lwf": self.weight * loss}, [])

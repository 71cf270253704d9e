"""Elastic Weight Consolidation with a diagonal Fisher (accumulated over stages)."""

from __future__ import annotations

from typing import Callable, Dict

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import LossModule


def estimate_fisher(module, action_loss, draw: Callable[[], TensorDictBase], batches: int = 20) -> Dict[str, torch.Tensor]:
    """Mean squared gradients of the action loss, per named parameter (a diagonal Fisher)."""
    params = {n: p for n, p in module.named_parameters()}
    fisher = {n: torch.zeros_like(p) for n, p in params.items()}
    was_training = module.training
    module.eval()
    for _ in range(batches):
        batch = draw()
        module.zero_grad(set_to_none=True)
        out = action_loss(batch)
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        grads = torch.autograd.grad(total, [p for p in params.values()], allow_unused=True)
        for (n, _), g in zip(params.items(), grads):
            if g is not None:
                fisher[n] += g.detach() ** 2 / batches
    module.train(was_training)
    return fisher


class EWCPenalty(LossModule):
    """``loss_ewc = weight / 2 * sum_i F_i (theta_i - theta*_i)^2`` over anchored parameters.

    ``fisher`` and ``anchor`` (parameter name -> tensor) may be given, or accumulated with
    :meth:`consolidate`; parameters the model gained after anchoring (a grown W_Q/W_K, new
    prompts) are not in the anchor and so are free.
    """

    def __init__(self, module, weight: float = 100.0, fisher: Dict[str, torch.Tensor] | None = None,
                 anchor: Dict[str, torch.Tensor] | None = None):
        super().__init__()
        # Not a submodule: the parameters belong to the policy (and to its optimiser).
        self._module = [module]
        self.weight = float(weight)
        self.fisher: Dict[str, torch.Tensor] = dict(fisher or {})
        self.anchor: Dict[str, torch.Tensor] = dict(anchor or {})
        if set(self.fisher) != set(self.anchor):
            raise ValueError("EWCPenalty: fisher and anchor must name the same parameters")

    @property
    def module(self):
        return self._module[0]

    def consolidate(self, fisher: Dict[str, torch.Tensor]) -> None:
        """Add a stage's Fisher and anchor the current weights."""
        for n, p in self.module.named_parameters():
            if n in fisher:
                self.fisher[n] = self.fisher.get(n, torch.zeros_like(p)) + fisher[n]
                self.anchor[n] = p.detach().clone()

    def forward(self, td: TensorDictBase) -> TensorDict:
        loss = torch.zeros(())
        for n, p in self.module.named_parameters():
            if n in self.fisher and p.requires_grad and p.shape == self.anchor[n].shape:
                loss = loss + (self.fisher[n] * (p - self.anchor[n]) ** 2).sum()
        return TensorDict({"loss_ewc": 0.5 * self.weight * loss}, [])

    def state(self) -> dict:
        return {"fisher": self.fisher, "anchor": self.anchor}

    def load(self, state: dict) -> None:
        self.fisher = dict(state["fisher"])
        self.anchor = dict(state["anchor"])

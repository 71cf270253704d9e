"""A pull toward the stage's starting weights (L2-SP, Li et al. 2018).

Fine-tuning from a few demos moves weights far from where pretraining left them; what was
general in the starting features is then traded for what fits the demos. L2-SP keeps the
trained weights near their starting point instead of near zero (plain weight decay):
``loss_anchor = weight / 2 * sum_i (theta_i - theta0_i)^2``.
"""

from __future__ import annotations

from typing import Dict, Iterable, Tuple

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import LossModule


class AnchorPenalty(LossModule):
    """``loss_anchor = weight / 2 * sum ||theta - theta0||^2`` over ``params`` (name, parameter),
    ``theta0`` their values when the penalty is built."""

    def __init__(self, params: Iterable[Tuple[str, torch.nn.Parameter]], weight: float):
        super().__init__()
        if not weight >= 0:
            raise ValueError(f"AnchorPenalty: weight must be >= 0, got {weight!r}")
        self.weight = float(weight)
        # Not submodules or buffers: the parameters belong to the policy (and to its optimiser),
        # the anchor to this stage alone.
        self._params = [(n, p) for n, p in params]
        if not self._params:
            raise ValueError("AnchorPenalty: no parameters to anchor")
        self.anchor: Dict[str, torch.Tensor] = {n: p.detach().clone() for n, p in self._params}

    def forward(self, td: TensorDictBase) -> TensorDict:
        loss = sum(((p - self.anchor[n]) ** 2).sum() for n, p in self._params)
        return TensorDict({"loss_anchor": 0.5 * self.weight * loss}, [])

    def distance(self) -> float:
        """``||theta - theta0||`` over the anchored parameters now."""
        with torch.no_grad():
            return float(sum(((p - self.anchor[n]) ** 2).sum() for n, p in self._params) ** 0.5)


__all__ = ["AnchorPenalty"]

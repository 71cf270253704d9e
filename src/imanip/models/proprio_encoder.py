"""Proprioception -> one input token for the Perceiver."""

from __future__ import annotations

from torch import Tensor, nn


class ProprioEncoder(nn.Module):
    """(B, in_dim) low-dimensional state -> (B, 1, out_dim).

    ``in_dim`` is whatever the data carries: PerAct's 4 (gripper open, two finger
    joints, timestep) or a longer vector that adds the end-effector position.
    """

    def __init__(self, in_dim: int = 4, out_dim: int = 64, hidden_dim: int = 64):
        super().__init__()
        self.in_dim = in_dim
        self.net = nn.Sequential(
            nn.Linear(in_dim, hidden_dim),
            nn.LeakyReLU(0.02, inplace=True),
            nn.Linear(hidden_dim, out_dim),
        )

    def forward(self, low_dim: Tensor) -> Tensor:
        if low_dim.dim() != 2 or low_dim.shape[-1] != self.in_dim:
            raise ValueError(f"ProprioEncoder: low_dim must be (B, {self.in_dim}), got {tuple(low_dim.shape)}")
        return self.net(low_dim.float()).unsqueeze(1)

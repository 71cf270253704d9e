"""Proprioception: its standardisation, and one input token for the Perceiver."""

from __future__ import annotations

import torch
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


class ProprioStandardizer(nn.Module):
    """Standardises ``low_dim`` with fixed per-feature statistics (buffers, saved with the
    weights). Identity until :meth:`set_stats` is called, usually once with the first
    stage's training data: later stages keep those statistics, so the inputs old skills
    were learned on keep their meaning.

    Why: the raw features move very little across an episode (the timestep changes by
    0.08 per keyframe, the finger joints have a std of 0.015), too little for the
    gripper and rotation heads to read them.
    """

    def __init__(self, dim: int, min_std: float = 1e-2):
        super().__init__()
        self.min_std = float(min_std)
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def set_stats(self, mean: Tensor, std: Tensor) -> None:
        mean, std = torch.as_tensor(mean, dtype=torch.float32), torch.as_tensor(std, dtype=torch.float32)
        if mean.shape != self.mean.shape or std.shape != self.std.shape:
            raise ValueError(
                f"ProprioStandardizer: stats must have shape {tuple(self.mean.shape)}, got {tuple(mean.shape)} and "
                f"{tuple(std.shape)}"
            )
        if not (torch.isfinite(mean).all() and torch.isfinite(std).all()):
            raise ValueError("ProprioStandardizer: stats must be finite")
        self.mean.copy_(mean)
        # A feature constant in the data would otherwise be scaled to infinity.
        self.std.copy_(std.clamp(min=self.min_std))

    @torch.no_grad()
    def fit(self, low_dim: Tensor) -> None:
        """Statistics of a (N, dim) sample of the data."""
        low_dim = torch.as_tensor(low_dim, dtype=torch.float32)
        if low_dim.dim() != 2 or low_dim.shape[0] < 2:
            raise ValueError(f"ProprioStandardizer.fit: expected (N >= 2, {self.mean.numel()}), got {tuple(low_dim.shape)}")
        self.set_stats(low_dim.mean(0), low_dim.std(0))

    def forward(self, low_dim: Tensor) -> Tensor:
        return (low_dim.float() - self.mean) / self.std

"""A 3D convolution that takes oneDNN's CPU kernel for one sample too.

PyTorch picks its native (im2col + GEMM) CPU kernel instead of oneDNN's for a float32
batch of one with few input channels (its rule reads the batch, the channel count and two
of the three spatial sizes, which fits 2D images). A policy acting in an environment runs
exactly that case on a 32^3 grid: the 10-channel stem took ~100 ms there, oneDNN ~3.5 ms,
and ``benchmarks/policy_forward.py`` times the whole forward pass both ways. Batches of
several samples already took oneDNN; their results do not change.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def _onednn_ready(x: Tensor) -> bool:
    # Under autocast the convolution must stay the op autocast casts (to bf16).
    # Under torch.compile the plain op is traced instead: inductor lowers it to oneDNN itself.
    return (not torch.compiler.is_compiling() and x.device.type == "cpu" and x.dtype == torch.float32
            and torch.backends.mkldnn.is_available()
            and torch.backends.mkldnn.enabled and not torch.is_autocast_enabled("cpu"))


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` (same parameters and state dict) whose float32 CPU forward with a
    kernel larger than one voxel always goes through oneDNN."""

    def forward(self, x: Tensor) -> Tensor:
        if (self.padding_mode == "zeros" and isinstance(self.padding, tuple) and max(self.kernel_size) > 1
                and x.dim() == 5 and _onednn_ready(x) and self.weight.dtype == torch.float32):
            return torch.mkldnn_convolution(x, self.weight, self.bias, self.padding, self.stride, self.dilation,
                                            self.groups)
        return super().forward(x)

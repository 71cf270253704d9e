"""A linear layer that can grow output columns: the W^scale = [W_old, W_new] of iManip."""

from __future__ import annotations

import math
from typing import List, Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class ExtendableLinear(nn.Module):
    """``y = x @ [W_base, W_ext1, W_ext2, ...]^T (+ bias on the base part)``.

    Each :meth:`extend` call appends one block of output features, stored as its own
    parameter in ``extensions`` so that a training stage can freeze everything but
    the newest block. :attr:`split_sizes` gives the block widths in output order.

    New blocks start either at zero (``init="zeros"``) or small and random
    (``init="normal"``, std ``init_std``, default ``1 / sqrt(in_features)``); the
    attention layer that owns a pair of these decides which (see
    :class:`~imanip.models.attention.Attention`).
    """

    def __init__(self, in_features: int, out_features: int, bias: bool = False):
        super().__init__()
        self.in_features = in_features
        self.base_features = out_features
        self.base = nn.Linear(in_features, out_features, bias=bias)
        self.extensions = nn.ParameterList()

    @property
    def split_sizes(self) -> List[int]:
        return [self.base_features, *[int(p.shape[0]) for p in self.extensions]]

    @property
    def out_features(self) -> int:
        return sum(self.split_sizes)

    @property
    def extra_features(self) -> int:
        return self.out_features - self.base_features

    def extend(self, d_new: int, init: str = "zeros", init_std: Optional[float] = None) -> nn.Parameter:
        if int(d_new) != d_new or d_new < 1:
            raise ValueError(f"ExtendableLinear.extend: d_new must be a positive int, got {d_new!r}")
        ref = self.base.weight
        weight = torch.zeros(int(d_new), self.in_features, device=ref.device, dtype=ref.dtype)
        if init == "normal":
            std = init_std if init_std is not None else 1.0 / math.sqrt(self.in_features)
            weight.normal_(0.0, std)
        elif init != "zeros":
            raise ValueError(f"ExtendableLinear.extend: init must be 'zeros' or 'normal', got {init!r}")
        param = nn.Parameter(weight)
        self.extensions.append(param)
        return param

    def forward(self, x: Tensor) -> Tensor:
        base = self.base(x)
        if not len(self.extensions):
            return base
        # Every block keeps its own matmul, so each block's output is bit-identical whatever
        # blocks come after it (one fused GEMM over more columns can round differently).
        return torch.cat([base, *(F.linear(x, w) for w in self.extensions)], dim=-1)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, split_sizes={self.split_sizes}"

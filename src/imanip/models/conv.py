"""3D convolutions that take oneDNN's CPU kernels for one sample too, and keep the layout.

PyTorch picks its native (im2col + GEMM) CPU kernel instead of oneDNN's for a float32
batch of one with few input channels (its rule reads the batch, the channel count and two
of the three spatial sizes, which fits 2D images). A policy acting in an environment runs
exactly that case on a 32^3 grid: the 10-channel stem took ~100 ms there, oneDNN ~3.5 ms,
and ``benchmarks/policy_forward.py`` times the whole forward pass both ways. Batches of
several samples already took oneDNN; their results do not change.

The native kernels also hand back a contiguous tensor whatever the input's layout, so one
native layer in a channels-last network (a pointwise head, the transposed convolution of
an up path, at batch 1) made the next oneDNN layer reorder its whole input first: at batch 1
those reorders were a fifth of the policy's forward pass. Pointwise convolutions on
channels-last input and transposed convolutions therefore take oneDNN as well.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Optional, Sequence

import torch
from torch import Tensor, nn


def _onednn_ready(x: Tensor) -> bool:
    # Under autocast the convolution must stay the op autocast casts (to bf16).
    # Under torch.compile the plain op is traced instead: inductor lowers it to oneDNN itself.
    return (not torch.compiler.is_compiling() and x.device.type == "cpu" and x.dtype == torch.float32
            and torch.backends.mkldnn.is_available()
            and torch.backends.mkldnn.enabled and not torch.is_autocast_enabled("cpu"))


def channels_last(x: Tensor) -> bool:
    """Laid out channels-last (and not also contiguous, as a tensor with one voxel is)."""
    return x.is_contiguous(memory_format=torch.channels_last_3d) and not x.is_contiguous()


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` (same parameters and state dict) whose float32 CPU forward goes through
    oneDNN when its kernel is larger than one voxel, or when its input is channels-last."""

    def forward(self, x: Tensor) -> Tensor:
        if (self.padding_mode == "zeros" and isinstance(self.padding, tuple) and x.dim() == 5
                and (max(self.kernel_size) > 1 or channels_last(x))
                and _onednn_ready(x) and self.weight.dtype == torch.float32):
            return torch.mkldnn_convolution(x, self.weight, self.bias, self.padding, self.stride, self.dilation,
                                            self.groups)
        return super().forward(x)


@lru_cache(maxsize=1)
def _transpose_op():
    """Inductor's oneDNN transposed convolution (it has no autograd formula of its own), or
    None where this build lacks it or registers it without a kernel for this CPU."""
    op = getattr(getattr(torch.ops, "mkldnn", None), "_convolution_transpose_pointwise", None)
    if op is None:
        return None
    try:
        with torch.no_grad():
            op(torch.ones(1, 1, 2, 2, 2), torch.ones(1, 1, 2, 2, 2), None, [0] * 3, [0] * 3, [1] * 3, [1] * 3, 1,
               "none", [], "")
    except RuntimeError:
        return None
    return op


def _transposed(x, weight, bias, padding, output_padding, stride, dilation, groups):
    return _transpose_op()(x, weight, bias, padding, output_padding, stride, dilation, groups, "none", [], "")


class _OneDNNTransposed(torch.autograd.Function):
    """oneDNN's transposed convolution forward; the backward is the one autograd runs for
    PyTorch's own (``aten.convolution_backward``), so the gradients are the same."""

    @staticmethod
    def forward(ctx, x, weight, bias, padding, output_padding, stride, dilation, groups):
        ctx.save_for_backward(x, weight)
        ctx.conf = (bias is not None, padding, output_padding, stride, dilation, groups)
        return _transposed(x, weight, bias, padding, output_padding, stride, dilation, groups)

    @staticmethod
    def backward(ctx, grad):
        x, weight = ctx.saved_tensors
        has_bias, padding, output_padding, stride, dilation, groups = ctx.conf
        mask = [ctx.needs_input_grad[0], ctx.needs_input_grad[1], has_bias and ctx.needs_input_grad[2]]
        gx, gw, gb = torch.ops.aten.convolution_backward(
            grad, x, weight, [weight.shape[1] * groups] if has_bias else None, stride, padding, dilation, True,
            output_padding, groups, mask)
        return gx, gw, gb if has_bias else None, None, None, None, None, None


class ConvTranspose3d(nn.ConvTranspose3d):
    """``nn.ConvTranspose3d`` (same parameters and state dict) whose float32 CPU forward
    goes through oneDNN. PyTorch takes oneDNN for a transposed convolution with several
    samples or a kernel wider than 3, but its native kernel for one sample and a 3^3 kernel
    (the UNet's up path in an episode): twice as slow, and it returns a contiguous tensor.
    The backward is PyTorch's."""

    def forward(self, x: Tensor, output_size: Optional[Sequence[int]] = None) -> Tensor:
        if (self.padding_mode != "zeros" or x.dim() != 5 or not _onednn_ready(x) or self.weight.dtype != torch.float32
                or _transpose_op() is None):
            return super().forward(x, output_size=output_size)
        output_padding = self._output_padding(x, output_size, self.stride, self.padding, self.kernel_size, 3,
                                              self.dilation)
        conf = (list(self.padding), list(output_padding), list(self.stride), list(self.dilation), self.groups)
        if torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in (x, self.weight, self.bias)):
            return _OneDNNTransposed.apply(x, self.weight, self.bias, *conf)
        return _transposed(x, self.weight, self.bias, *conf)

"""Under bf16 autocast every convolution of the ``cpu`` policy computes what float64 does,
up to bf16 rounding. torch 2.13's CPU bf16 kernel for kernel = stride = 4 on 16 input
channels (the ``cpu`` size's patch embedding) returned values 120 % off on AMX CPUs while
its gradients were right: the network trained on one function and was scored on another."""

import pytest
import torch
import torch.nn.functional as F
from model_helpers import make_batch
from torch import nn

from imanip.models import PolicyConfig, VoxelPolicy, VoxelPolicyModule
from imanip.models.patching import PatchEmbed3d

BF16 = torch.bfloat16
TOLERANCE = 0.02  # bf16 keeps 8 bits of mantissa: about 3e-3 relative error per layer


def _reference(conv: nn.Module, x: torch.Tensor, size=None) -> torch.Tensor:
    """The layer in float64; ``size``: a transposed convolution's output size (it picks
    the output padding, as ``output_size=`` does in the model)."""
    w, b = conv.weight.double(), None if conv.bias is None else conv.bias.double()
    if isinstance(conv, nn.ConvTranspose3d):
        plain = F.conv_transpose3d(x.double(), w, b, conv.stride, conv.padding, 0, conv.groups, conv.dilation)
        extra = tuple(s - p for s, p in zip(size, plain.shape[-3:])) if size is not None else 0
        return F.conv_transpose3d(x.double(), w, b, conv.stride, conv.padding, extra, conv.groups, conv.dilation)
    return F.conv3d(x.double(), w, b, conv.stride, conv.padding, conv.dilation, conv.groups)


def _relative(a: torch.Tensor, ref: torch.Tensor) -> float:
    return ((a.double() - ref).norm() / ref.norm().clamp_min(1e-12)).item()


@pytest.mark.parametrize("channels", [16, 24, 32])
def test_patch_embedding_is_exact_under_bf16_autocast(channels):
    torch.manual_seed(0)
    embed = PatchEmbed3d(channels, 64, 4)
    x = torch.randn(2, channels, 16, 16, 16)
    ref = F.leaky_relu(_reference(embed.proj, x), 0.02).flatten(2).transpose(1, 2)
    with torch.no_grad(), torch.autocast("cpu", dtype=BF16):
        out = embed(x)
    assert _relative(out, ref) < 1e-5  # run in float32: exact, not just bf16-close


def test_every_convolution_of_the_cpu_policy_agrees_with_float64_under_bf16():
    torch.manual_seed(0)
    cfg = PolicyConfig.cpu(autocast="bfloat16", voxel_size=32, lang_vocab_size=256)
    module = VoxelPolicyModule(VoxelPolicy(cfg)).eval()
    seen = []

    def record(conv, inputs, output):
        seen.append((conv, inputs[0].detach().float().clone(), output.detach().float().clone()))

    handles = [m.register_forward_hook(record) for m in module.modules()
               if isinstance(m, (nn.Conv3d, nn.ConvTranspose3d))]
    with torch.no_grad():
        module(make_batch(batch=2, n=2048, voxel_size=32, proprio_dim=cfg.proprio_dim))
    for h in handles:
        h.remove()
    assert any(isinstance(c, nn.Conv3d) and c.stride == (4, 4, 4) for c, _, _ in seen), "the patch embedding ran"
    wrong = []
    for conv, x, out in seen:
        ref = _reference(conv, x, out.shape[-3:])
        if _relative(out, ref) > TOLERANCE:
            wrong.append((conv, round(_relative(out, ref), 3)))
    assert not wrong, f"convolutions off under bf16 autocast: {wrong}"

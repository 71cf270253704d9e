"""imanip.models.conv.Conv3d computes what nn.Conv3d computes, through oneDNN when it can."""

import pytest
import torch
from torch import nn

from imanip.models.conv import Conv3d

pytestmark = pytest.mark.skipif(not torch.backends.mkldnn.is_available(), reason="no oneDNN in this torch build")


@pytest.mark.parametrize("batch,stride,channels_last", [(1, 1, False), (1, 1, True), (1, 2, True), (3, 1, False)])
def test_outputs_and_gradients_match_nn_conv3d(batch, stride, channels_last):
    torch.manual_seed(0)
    ours = Conv3d(10, 16, 3, stride=stride, padding=1)
    ref = nn.Conv3d(10, 16, 3, stride=stride, padding=1)
    ref.load_state_dict(ours.state_dict())
    x = torch.randn(batch, 10, 9, 9, 9)
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last_3d)
    xa, xb = x.clone().requires_grad_(), x.clone().requires_grad_()
    ya, yb = ours(xa), ref(xb)
    assert ya.shape == yb.shape and torch.allclose(ya, yb, atol=1e-5)
    ya.square().sum().backward()
    yb.square().sum().backward()
    assert torch.allclose(xa.grad, xb.grad, atol=1e-4)
    assert torch.allclose(ours.weight.grad, ref.weight.grad, rtol=1e-4, atol=1e-3)


def test_one_sample_takes_onednn_and_autocast_keeps_its_cast():
    from torch.profiler import ProfilerActivity, profile

    conv = Conv3d(10, 16, 3, padding=1)
    x = torch.randn(1, 10, 8, 8, 8)
    with torch.no_grad(), profile(activities=[ProfilerActivity.CPU]) as prof:
        conv(x)
    names = {e.key for e in prof.key_averages()}
    # PyTorch's own rule would send this one sample with 10 channels to its native kernel
    assert "aten::mkldnn_convolution" in names and "aten::slow_conv3d_forward" not in names
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        assert conv(x).dtype == torch.bfloat16


def test_a_pointwise_kernel_keeps_pytorchs_choice():
    conv = Conv3d(4, 2, 1)
    x = torch.randn(1, 4, 5, 5, 5)
    assert torch.allclose(conv(x), nn.functional.conv3d(x, conv.weight, conv.bias))


@pytest.mark.parametrize("channels_last,grad", [(False, True), (True, True), (True, False)])
def test_transposed_outputs_and_gradients_match_nn_conv_transpose3d(channels_last, grad, monkeypatch):
    import imanip.models.conv as conv

    calls = []
    op = conv._transposed
    monkeypatch.setattr(conv, "_transposed", lambda *a: calls.append(1) or op(*a))
    torch.manual_seed(0)
    ours = conv.ConvTranspose3d(8, 4, 3, stride=2, padding=1)
    ref = nn.ConvTranspose3d(8, 4, 3, stride=2, padding=1)
    ref.load_state_dict(ours.state_dict())
    # one sample and a 3^3 kernel: the case PyTorch sends to its native kernel
    x = torch.randn(1, 8, 5, 5, 5)
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last_3d)
    xa, xb = x.clone().requires_grad_(grad), x.clone().requires_grad_(grad)
    # output_size picks the output padding (9 or 10 voxels from 5), as the UNet's up path does
    for size in ((9, 9, 9), (10, 10, 10)):
        with torch.set_grad_enabled(grad):
            ya, yb = ours(xa, output_size=size), ref(xb, output_size=size)
        assert ya.shape == yb.shape == (1, 4, *size) and torch.allclose(ya, yb, atol=1e-5)
        # channels-last in, channels-last out: the next oneDNN layer reads it without a reorder
        assert ya.is_contiguous(memory_format=torch.channels_last_3d) == channels_last
    assert len(calls) == 2  # oneDNN's kernel ran, not the fallback
    if grad:
        assert type(ya.grad_fn).__name__ == "_OneDNNTransposedBackward"
        ya.square().sum().backward()
        yb.square().sum().backward()
        assert torch.allclose(xa.grad, xb.grad, atol=1e-4)
        assert torch.allclose(ours.weight.grad, ref.weight.grad, rtol=1e-4, atol=1e-3)
        assert torch.allclose(ours.bias.grad, ref.bias.grad, rtol=1e-4, atol=1e-3)


def test_a_transposed_layer_with_only_its_bias_trainable_still_gets_the_bias_gradient():
    from imanip.models.conv import ConvTranspose3d

    layer = ConvTranspose3d(4, 2, 3, stride=2, padding=1)
    layer.weight.requires_grad_(False)
    layer(torch.randn(1, 4, 3, 3, 3)).sum().backward()
    assert layer.bias.grad is not None and torch.allclose(layer.bias.grad, torch.full((2,), 125.0))


def test_a_pointwise_kernel_on_channels_last_input_keeps_the_layout():
    conv = Conv3d(4, 2, 1)
    x = torch.randn(1, 4, 5, 5, 5).contiguous(memory_format=torch.channels_last_3d)
    y = conv(x)
    assert torch.allclose(y, nn.functional.conv3d(x, conv.weight, conv.bias), atol=1e-6)
    assert y.is_contiguous(memory_format=torch.channels_last_3d)

"""benchmarks/layout_ab.py and benchmarks/conv_backward.py print their timings, ratios and checks."""

import json

from torch import nn

from benchmark_scripts import load_benchmark


def test_layout_ab_times_both_arms_on_equal_outputs(capsys):
    bench = load_benchmark("layout_ab")
    assert bench.main(["--seconds", "0.2", "--rounds", "1"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(out["forward_b1"]["per_s_median"]) == {"channels_last_kept", "previous"}
    assert out["forward_b1"]["ratio"] > 0 and out["forward_max_abs_diff"] < 1e-3
    assert out["hardware"]["cpu"]


def test_the_previous_arm_runs_pytorchs_own_pointwise_and_transposed_kernels():
    from imanip.models import PolicyConfig, VoxelPolicy
    from imanip.models import conv

    bench = load_benchmark("layout_ab")
    before = bench.previous_layout(VoxelPolicy(PolicyConfig.cpu()))
    kinds = {type(m) for m in before.modules() if isinstance(m, (nn.Conv3d, nn.ConvTranspose3d))}
    assert conv.ConvTranspose3d not in kinds and conv.Conv3d not in kinds
    assert nn.ConvTranspose3d in kinds and nn.Conv3d in kinds


def test_conv_backward_splits_each_layer_by_pass(capsys):
    bench = load_benchmark("conv_backward")
    assert bench.main(["--side", "6", "--batch", "1", "--repeats", "1", "--threads", "1"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for layer in out["layers"].values():
        for layout in ("channels_last", "contiguous"):
            assert {"forward_ms", "input_grad_ms", "weight_grad_ms"} <= set(layer[layout])
            assert all(layer[layout][k] > 0 for k in ("forward_ms", "input_grad_ms", "weight_grad_ms"))


def test_optimizer_step_times_each_kernel(capsys):
    bench = load_benchmark("optimizer_step")
    assert bench.main(["--threads", "1", "--repeats", "1"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"Adam_loop", "Adam_foreach", "Adam_fused", "AdamW_fused"} <= set(out["ms"])
    assert all(v > 0 for v in out["ms"].values()) and out["tensors"] > 100

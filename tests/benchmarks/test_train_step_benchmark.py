"""benchmarks/train_step.py's reference network and layouts: real networks, every part trained."""

import torch

from benchmark_scripts import load_benchmark


def test_the_peract_reference_trains_every_parameter_on_the_policys_batches():
    bench = load_benchmark("train_step")
    reference = load_benchmark("peract_reference")
    PerActReference, reference_loss = reference.PerActReference, reference.reference_loss

    from imanip.models import PolicyConfig

    cfg = PolicyConfig.cpu(**bench.RECIPE)
    torch.manual_seed(0)
    net = PerActReference(cfg).train()
    loss = reference_loss(net, bench.synthetic_batch(cfg, 2))
    loss.backward()
    dead = [n for n, p in net.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    # the language table's rows for unused words get no gradient; everything else must
    assert all(n.startswith("language.") for n in dead), dead
    assert torch.isfinite(loss) and loss.item() > 0
    narrow = PerActReference(cfg, attention="policy")
    assert sum(p.numel() for p in narrow.parameters()) < sum(p.numel() for p in net.parameters())


def test_the_layouts_are_the_recipe_with_only_their_named_changes():
    bench = load_benchmark("train_step")
    from imanip.models import PolicyConfig, VoxelPolicy

    sizes = {name: sum(p.numel() for p in VoxelPolicy(PolicyConfig.cpu(**bench.RECIPE, **over)).parameters())
             for name, over in bench.LAYOUTS.items()}
    assert sizes["recipe"] > sizes["one_unet_level"] > sizes["one_level_fuse1"] > sizes["one_level_fuse1_stem1"]

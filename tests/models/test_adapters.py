"""Per-skill low-rank adapters (VoxelPolicy.add_adapters): growth exact, routed by instruction,
each adapter read and trained by its own skill's rows alone."""

import pytest
import torch
from model_helpers import make_batch, tiny_config

from imanip.models import VoxelPolicy, VoxelPolicyModule
from imanip.models.adapters import Adapted

HEADS = [("q", "trans"), ("q", "rot"), ("q", "grip"), ("q", "collision"), "features"]
NEW = {"push": ["push the red button"]}  # make_batch's third row


def _outputs(module, td):
    with torch.no_grad():
        out = module(td.clone())
    return {k: out[k].clone() for k in HEADS}


def _perturb(policy, skill, scale=0.3):
    with torch.no_grad():
        for name, p in policy.named_parameters():
            if f".adapters.{skill}." in name:
                p.add_(torch.randn_like(p) * scale)


@pytest.mark.parametrize("targets", [("encoder", "decoder"), ("decoder",), ("encoder", "decoder", "perceiver")])
def test_adapters_leave_outputs_bit_identical_and_move_only_their_rows(targets):
    torch.manual_seed(0)
    module = VoxelPolicyModule(VoxelPolicy(tiny_config())).eval()
    td = make_batch(batch=4)  # instructions: cube, drawer, red button, stack
    ref = _outputs(module, td)
    new = module.policy.add_adapters(NEW, rank=2, targets=targets)
    assert new and module.policy.route(list(td["instruction"])) == ["", "", "push", ""]
    after = _outputs(module, td)
    assert all(torch.equal(ref[k], after[k]) for k in HEADS), "growth is exact"
    _perturb(module.policy, "push")
    moved = _outputs(module, td)
    for k in HEADS:
        same = [torch.equal(ref[k][i], moved[k][i]) for i in range(4)]
        assert same == [True, True, False, True], (k, same)
    # the same row alone: the adapted row does not depend on its batch's other rows' skills
    alone = _outputs(module, td[2:3])
    torch.testing.assert_close(alone[("q", "trans")], moved[("q", "trans")][2:3], rtol=1e-5, atol=1e-5)


def test_an_adapter_is_trained_by_its_own_rows_only():
    torch.manual_seed(1)
    module = VoxelPolicyModule(VoxelPolicy(tiny_config())).train()
    module.policy.add_adapters(NEW, rank=2)
    _perturb(module.policy, "push")  # an up projection at zero would pass no gradient to its down one
    adapter = [p for n, p in module.policy.named_parameters() if ".adapters.push." in n]
    shared = [p for n, p in module.policy.named_parameters() if ".adapters." not in n and p.requires_grad]
    td = make_batch(batch=4)
    out = module(td.clone())
    keys = HEADS + [("q", "offset")] * module.policy.config.offset_head
    old_rows = sum(out[k][[0, 1, 3]].square().mean() for k in keys)
    grads = torch.autograd.grad(old_rows, adapter, allow_unused=True)
    assert all(g is None or not g.any() for g in grads), "old rows reach no adapter weight"
    out = module(td.clone())
    new_row = sum(out[k][2].square().mean() for k in keys)
    grads = torch.autograd.grad(new_row, adapter + shared, allow_unused=True)
    assert sum(1 for g in grads[:len(adapter)] if g is not None and g.any()) == len(adapter), "every adapter weight learns"


def test_adapters_replay_into_a_loadable_model_and_have_their_groups():
    torch.manual_seed(2)
    a = VoxelPolicy(tiny_config())
    a.add_adapters(NEW, rank=2)
    _perturb(a, "push")
    groups = a.parameter_groups()
    assert groups["adapters"] and not groups["adapters_old"]
    assert all(".adapters.push." in n for n, _ in groups["adapters"])
    assert any(n.endswith(".base.weight") for n, _ in groups["encoder"]), "the adapted layer stays the encoder's"
    a.add_adapters({"stack": ["stack the blocks"]}, rank=2)
    groups = a.parameter_groups()
    assert {n.split(".adapters.")[1].split(".")[0] for n, _ in groups["adapters_old"]} == {"push"}
    b = VoxelPolicy(tiny_config())
    b.replay_growth(a.growth_log)
    b.load_state_dict(a.state_dict())
    td = make_batch(batch=4)
    ra, rb = _outputs(VoxelPolicyModule(a).eval(), td), _outputs(VoxelPolicyModule(b).eval(), td)
    assert all(torch.equal(ra[k], rb[k]) for k in HEADS)
    assert isinstance(b.decoder.trans_head, Adapted) and sorted(b.decoder.trans_head.adapters) == ["push", "stack"]


def test_bad_adapter_requests_are_named():
    policy = VoxelPolicy(tiny_config())
    with pytest.raises(ValueError, match="targets must be among"):
        policy.add_adapters(NEW, targets=("language",))
    with pytest.raises(ValueError, match="rank must be a positive int"):
        policy.add_adapters(NEW, rank=0)
    with pytest.raises(ValueError, match="'put it away'.*also one of 's0'.*adapters would take"):
        policy.add_adapters({"s1": ["put it away"]}, others={"s0": ["put it away"]})
    policy.add_adapters(NEW)
    with pytest.raises(ValueError, match="already has an adapter|already routes"):
        policy.add_adapters(NEW)
    with pytest.raises(ValueError, match="adapters and heads are alternatives"):
        policy.add_heads({"stack": ["stack the blocks"]})


def test_acting_on_one_skills_batch_runs_the_merged_weights_and_follows_their_changes():
    torch.manual_seed(3)
    module = VoxelPolicyModule(VoxelPolicy(tiny_config())).eval()
    module.policy.add_adapters(NEW, rank=2, targets=("encoder", "decoder", "perceiver"))
    _perturb(module.policy, "push")
    row = make_batch(batch=4)[2:3]
    merged = _outputs(module, row)  # no gradient, every row the adapter's skill: merged weights
    with torch.enable_grad():
        out = module(row.clone())
        summed = {k: out[k].detach() for k in HEADS}  # W x + U D x
    for k in HEADS:
        torch.testing.assert_close(merged[k], summed[k], rtol=1e-4, atol=1e-4)
    # a step of the trainer's fused Adam, which updates in place without bumping the tensors'
    # versions: a merge kept from before must not be served
    params = [p for n, p in module.policy.named_parameters() if ".adapters.push." in n]
    optimiser = torch.optim.Adam(params, lr=0.1, fused=True)
    with torch.enable_grad():
        out = module(row.clone())
        sum(out[k].square().mean() for k in HEADS).backward()
    optimiser.step()
    again = _outputs(module, row)
    with torch.enable_grad():
        out = module(row.clone())
        fresh = {k: out[k].detach() for k in HEADS}
    assert not torch.equal(again[("q", "trans")], merged[("q", "trans")])
    torch.testing.assert_close(again[("q", "trans")], fresh[("q", "trans")], rtol=1e-4, atol=1e-4)

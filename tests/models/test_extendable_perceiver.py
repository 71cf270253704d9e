import pytest
import torch
from model_helpers import make_batch, tiny_config

from imanip.models import PARAMETER_GROUPS, Attention, ExtendableLinear, VoxelPolicy, VoxelPolicyModule
from imanip.objectives import KeyframeActionLoss

HEADS = [("q", "trans"), ("q", "rot"), ("q", "grip"), ("q", "collision"), "features"]


def _outputs(module, td):
    with torch.no_grad():
        out = module(td.clone())
    return {k: out[k].clone() for k in HEADS}


def _assert_same(a, b):
    for k in HEADS:
        assert torch.equal(a[k], b[k]), f"{k} changed: max diff {(a[k] - b[k]).abs().max().item()}"


def test_extendable_linear_keeps_base_output():
    lin = ExtendableLinear(6, 4)
    x = torch.randn(3, 6)
    y0 = lin(x)
    lin.extend(2, init="normal")
    lin.extend(3)
    y = lin(x)
    assert lin.split_sizes == [4, 2, 3] and y.shape == (3, 9)
    assert torch.equal(y[:, :4], y0) and (y[:, 6:] == 0).all()
    with pytest.raises(ValueError, match="d_new"):
        lin.extend(0)


def test_attention_extension_is_exact_and_learnable():
    attn = Attention(16, heads=2, dim_head=8, extendable=True).eval()
    x = torch.randn(2, 5, 16)
    y0 = attn(x)
    w_q, w_k = attn.extend(4)
    y1 = attn(x)
    assert torch.equal(y0, y1)
    y1.square().sum().backward()
    # W_K_new = 0 gives W_Q_new no gradient at first, but W_K_new does get one.
    assert w_k.grad.abs().sum() > 0
    assert w_q.grad.abs().sum() == 0
    with pytest.raises(ValueError, match="divisible by heads"):
        attn.extend(3)


@pytest.mark.parametrize("autocast", [None, "bfloat16"])
def test_extend_and_add_prompts_leave_outputs_bit_identical(autocast):
    torch.manual_seed(0)
    module = VoxelPolicyModule(VoxelPolicy(tiny_config(autocast=autocast))).eval()
    td = make_batch(batch=2)
    ref = _outputs(module, td)
    module.add_prompts(["pick_cube", "open_drawer"])
    _assert_same(ref, _outputs(module, td))
    module.extend(4)
    _assert_same(ref, _outputs(module, td))
    module.add_prompts(["push_button"], length=2)
    module.extend(2)
    _assert_same(ref, _outputs(module, td))


def test_new_parameters_become_live_after_training():
    torch.manual_seed(0)
    policy = VoxelPolicy(tiny_config())
    module = VoxelPolicyModule(policy)
    td = make_batch(batch=2)
    policy.add_prompts(["a"])
    policy.extend()
    loss = KeyframeActionLoss(module)
    opt = torch.optim.Adam(policy.parameters(), lr=1e-2)
    for _ in range(3):
        out = loss(td)
        total = sum(v for k, v in out.items() if k.startswith("loss"))
        opt.zero_grad()
        total.backward()
        opt.step()
    assert policy.perceiver.prompt_gates["a"].abs().item() > 0
    assert all(b.attn.to_k.extensions[-1].abs().sum() > 0 for b in policy.perceiver.blocks)


def test_parameter_groups_partition_and_follow_growth():
    policy = VoxelPolicy(tiny_config())
    all_params = {id(p) for p in policy.parameters()}

    def grouped():
        groups = policy.parameter_groups()
        assert set(groups) == set(PARAMETER_GROUPS)
        ids = [id(p) for g in groups.values() for _, p in g]
        assert len(ids) == len(set(ids)), "a parameter is in two groups"
        return groups, set(ids)

    groups, ids = grouped()
    assert ids == all_params
    assert groups["perceiver_extensions"] == [] and groups["prompts"] == []
    assert any(n.startswith("language_encoder.") for n, _ in groups["encoder"])
    assert any(n.startswith("decoder.") for n, _ in groups["decoder"])

    policy.add_prompts(["s0", "s1"])
    policy.extend(4)
    groups, ids = grouped()
    assert ids == {id(p) for p in policy.parameters()}
    assert {n.split(".")[2] for n, _ in groups["prompts"]} == {"s0", "s1"}
    assert len(groups["perceiver_extensions"]) == 2 * policy.config.depth  # W_Q and W_K per block

    policy.add_prompts(["s2"])
    policy.extend(2)
    groups, _ = grouped()
    assert {n.split(".")[2] for n, _ in groups["prompts"]} == {"s2"}
    assert {n.split(".")[2] for n, _ in groups["prompts_old"]} == {"s0", "s1"}
    assert all(n.endswith("extensions.1") for n, _ in groups["perceiver_extensions"])
    assert sum(n.endswith("extensions.0") for n, _ in groups["perceiver"]) == 2 * policy.config.depth


def test_frozen_groups_stay_bit_identical_under_adam():
    torch.manual_seed(0)
    policy = VoxelPolicy(tiny_config())
    module = VoxelPolicyModule(policy)
    policy.add_prompts(["base_skill"])
    policy.add_prompts(["new_skill"])
    policy.extend()
    frozen = ["encoder", "perceiver", "prompts_old"]
    policy.freeze(frozen)
    groups = policy.parameter_groups()
    before = {g: [p.detach().clone() for _, p in groups[g]] for g in PARAMETER_GROUPS}
    opt = torch.optim.Adam(policy.trainable_parameters(), lr=1e-2, weight_decay=1e-4)
    loss = KeyframeActionLoss(module)
    td = make_batch(batch=2)
    for _ in range(4):
        out = loss(td)
        total = sum(v for k, v in out.items() if k.startswith("loss"))
        opt.zero_grad()
        total.backward()
        opt.step()
    for g in frozen:
        for (name, p), p0 in zip(groups[g], before[g]):
            assert torch.equal(p, p0), f"frozen {name} changed"
    for g in ("prompts", "perceiver_extensions", "decoder"):
        assert any(not torch.equal(p, p0) for (_, p), p0 in zip(groups[g], before[g])), f"{g} did not train"


def test_growth_log_replays_into_a_loadable_model():
    cfg = tiny_config()
    a = VoxelPolicy(cfg)
    a.add_prompts(["s0"])
    a.extend(4)
    b = VoxelPolicy(cfg)
    b.replay_growth(a.growth_log)
    b.load_state_dict(a.state_dict())
    assert b.skills == ["s0"]


def test_growth_rejects_bad_requests():
    policy = VoxelPolicy(tiny_config())
    policy.add_prompts(["s0"])
    with pytest.raises(ValueError, match="already have prompts"):
        policy.add_prompts(["s0"])
    with pytest.raises(ValueError, match="'.' is not allowed"):
        policy.add_prompts(["v1.2"])
    with pytest.raises(ValueError, match="divisible by heads"):
        policy.extend(3)
    with pytest.raises(ValueError, match="unknown groups"):
        policy.freeze(["everything"])


def test_padding_is_ignored_and_a_bad_mask_or_pooled_instruction_is_named():
    from imanip.models.perceiver import ExtendablePerceiverIO

    net = ExtendablePerceiverIO(num_patches=8, token_dim=16, lang_dim=12, lang_max_length=4, num_latents=4,
                                latent_dim=16, depth=1, latent_heads=2, latent_dim_head=8, cross_heads=1,
                                cross_dim_head=8, language_bias=True).eval()
    vox, lang, prop = torch.randn(2, 8, 16), torch.randn(2, 4, 12), torch.randn(2, 1, 16)
    pad = torch.tensor([[False, False, True, True], [False, False, False, True]])
    out, _ = net(vox, lang, pad, prop)
    assert out.shape == (2, 8, 16)
    # padded tokens are ignored: changing them changes nothing
    noisy = lang.clone()
    noisy[0, 2:] = 100.0
    assert torch.allclose(net(vox, noisy, pad, prop)[0], out, atol=1e-5)
    with pytest.raises(ValueError, match="pad mask must be bool, True marking padding; got torch.float32"):
        net(vox, lang, pad.float(), prop)
    with pytest.raises(ValueError, match=r"pooled instruction must be \(2, 12\), got \(2, 16\)"):
        net(vox, lang, pad, prop, pooled=torch.randn(2, 16))

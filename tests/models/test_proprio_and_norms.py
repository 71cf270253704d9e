"""The three learning changes: proprio standardisation, proprio into the heads, GroupNorm."""

import pytest
import torch
from model_helpers import make_batch, tiny_config

from imanip.models import VoxelPolicy, VoxelPolicyModule
from imanip.models.proprio_encoder import ProprioStandardizer
from imanip.training.checkpoint import build_policy, policy_state


def test_standardizer_is_identity_until_fitted_then_standardises():
    norm = ProprioStandardizer(3)
    x = torch.tensor([[1.0, 2.0, 3.0]])
    assert torch.equal(norm(x), x)
    data = torch.randn(500, 3) * torch.tensor([0.015, 2.0, 0.0]) + torch.tensor([0.02, -1.0, 5.0])
    norm.fit(data)
    z = norm(data)
    assert torch.allclose(z[:, :2].mean(0), torch.zeros(2), atol=1e-4)
    assert torch.allclose(z[:, :2].std(0), torch.ones(2), atol=1e-3)
    # a constant feature is centred, not blown up
    assert torch.allclose(z[:, 2], torch.zeros(500)) and norm.std[2] == pytest.approx(norm.min_std)


def test_standardizer_rejects_wrong_shapes_and_non_finite_stats():
    norm = ProprioStandardizer(4)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        norm.set_stats(torch.zeros(3), torch.ones(3))
    with pytest.raises(ValueError, match="finite"):
        norm.set_stats(torch.full((4,), float("nan")), torch.ones(4))
    with pytest.raises(ValueError, match="N >= 2"):
        norm.fit(torch.zeros(1, 4))


def test_fitted_stats_travel_with_the_weights_and_change_the_output():
    torch.manual_seed(0)
    policy = VoxelPolicy(tiny_config(input_dropout=0.0, attn_dropout=0.0)).eval()
    td = make_batch(batch=2, n=256, seed=3)
    module = VoxelPolicyModule(policy).eval()
    before = module(td.clone())["q", "grip"]
    policy.fit_proprio_stats(torch.randn(64, policy.config.proprio_dim) * 0.05 + 0.3)
    after = module(td.clone())["q", "grip"]
    assert not torch.allclose(before, after)
    rebuilt = build_policy(policy_state(module)).eval()
    assert torch.equal(rebuilt.policy.proprio_norm.std, policy.proprio_norm.std)
    assert torch.allclose(rebuilt(td.clone())["q", "grip"], after)


def test_a_checkpoint_without_proprio_stats_loads_with_identity_stats():
    policy = VoxelPolicy(tiny_config())
    state = policy_state(policy)
    state["state_dict"] = {k: v for k, v in state["state_dict"].items() if not k.startswith("proprio_norm.")}
    rebuilt = build_policy(state)
    assert torch.equal(rebuilt.policy.proprio_norm.mean, torch.zeros(policy.config.proprio_dim))
    assert torch.equal(rebuilt.policy.proprio_norm.std, torch.ones(policy.config.proprio_dim))


def test_proprio_reaches_the_heads_mlp_directly():
    cfg = tiny_config()
    on = VoxelPolicy(cfg).decoder
    off = VoxelPolicy(tiny_config(proprio_to_heads=False, head_norm=False)).decoder
    assert on.mlp[0].in_features == off.mlp[0].in_features + cfg.proprio_dim
    assert isinstance(on.mlp[-1], torch.nn.LayerNorm) and not isinstance(off.mlp[-1], torch.nn.LayerNorm)
    with pytest.raises(ValueError, match="ActionDecoder: proprio must be"):
        on(torch.zeros(1, cfg.num_patches, cfg.token_dim), torch.zeros(1, cfg.voxel_feat_dim, *[cfg.voxel_size] * 3))


def test_group_norm_is_where_the_config_says():
    def norms(policy):
        return sum(isinstance(m, torch.nn.GroupNorm) for m in policy.modules())

    assert norms(VoxelPolicy(tiny_config(conv_norm=None))) == 0
    grouped = VoxelPolicy(tiny_config(conv_norm="group"))
    # every 3x3x3 block of the UNet (stem, down pairs, up fusions) and the decoder's fusion
    levels = len(grouped.config.unet_channels)
    assert norms(grouped) == 1 + 2 * (levels - 1) + (levels - 1) + 1
    with pytest.raises(ValueError, match="conv_norm must be None or 'group'"):
        VoxelPolicy(tiny_config(conv_norm="batch"))


def test_a_frozen_group_normed_encoder_computes_the_same_in_train_mode():
    # GroupNorm keeps no running statistics: freezing really freezes what it computes,
    # whatever batches later stages feed it.
    torch.manual_seed(0)
    policy = VoxelPolicy(tiny_config(conv_norm="group"))
    policy.freeze(["encoder"])
    grid = torch.rand(2, 10, *[policy.config.voxel_size] * 3)
    first = policy.voxel_encoder(grid).detach()
    policy.train()
    for _ in range(3):
        policy.voxel_encoder(torch.rand(4, 10, *[policy.config.voxel_size] * 3) * 5)
    assert torch.equal(policy.voxel_encoder(grid), first)


def test_local_feature_heads_read_the_demonstrated_voxel_in_training_and_the_argmax_otherwise():
    torch.manual_seed(0)
    module = VoxelPolicyModule(VoxelPolicy(tiny_config(local_features=True, input_dropout=0.0, attn_dropout=0.0)))
    from imanip.models.voxelizer import point_to_voxel_index

    cfg = module.policy.config
    td = make_batch(batch=2, n=256, seed=3)
    # two occupied voxels (empty space looks the same everywhere in an untrained network)
    td["action", "trans_idx"] = point_to_voxel_index(td["obs", "points"][:, 0], cfg.scene_bounds, cfg.voxel_size).long()
    moved = td.clone()
    moved["action", "trans_idx"] = point_to_voxel_index(td["obs", "points"][:, 1], cfg.scene_bounds, cfg.voxel_size).long()
    module.train()
    assert not torch.allclose(module(td.clone())["q", "rot"], module(moved.clone())["q", "rot"])
    module.eval()
    # evaluation never reads the label: the same outputs whatever it says, and the same as
    # teacher forcing at the predicted voxel
    assert torch.equal(module(td.clone())["q", "rot"], module(moved.clone())["q", "rot"])
    with torch.no_grad():
        plain = module(td.clone())
        flat = plain["q", "trans"].reshape(2, -1).argmax(-1)
        v = module.policy.config.voxel_size
        argmax = torch.stack([flat // (v * v), (flat // v) % v, flat % v], -1)
        forced = module.policy(td["obs", "points"], td["obs", "colors"], td["obs", "low_dim"], list(td["instruction"]),
                               target_index=argmax)
    assert torch.allclose(forced["rot"], plain["q", "rot"])


def test_without_timestep_input_the_outputs_ignore_the_timestep_but_not_the_gripper():
    torch.manual_seed(0)
    td = make_batch(batch=2, n=256, seed=5)
    for key in ("points", "colors", "low_dim"):
        td["obs", key][1] = td["obs", key][0]
    instruction = td["instruction"][0]
    td["obs", "low_dim"][1, -1] -= 1.2  # the same state, later in the episode
    for timestep_input in (True, False):
        module = VoxelPolicyModule(VoxelPolicy(tiny_config(timestep_input=timestep_input))).eval()
        out = module(td.clone().set("instruction", [instruction] * 2))
        moved = (out["q", "trans"][0] - out["q", "trans"][1]).abs().max()
        assert (moved > 0) == timestep_input, f"timestep_input={timestep_input}: trans moved by {moved}"
    # the rest of the proprioception still counts without the timestep
    td["obs", "low_dim"][1, 0] += 1.0
    out = module(td.clone().set("instruction", [instruction] * 2))
    assert (out["q", "grip"][0] - out["q", "grip"][1]).abs().max() > 0

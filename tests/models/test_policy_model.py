import dataclasses

import pytest
import torch
from model_helpers import BOUNDS, make_batch, tiny_config
from tensordict import NonTensorData, TensorDict

from imanip.models import (
    PolicyConfig,
    TokenEmbeddingLanguageEncoder,
    VoxelPolicy,
    VoxelPolicyModule,
    as_env_action,
    decode_action,
    encode_keyframe_action,
    point_to_voxel_index,
    quaternion_geodesic_deg,
)


def _check_outputs(td, b, v, hidden):
    assert td["q", "trans"].shape == (b, v, v, v)
    assert td["q", "rot"].shape == (b, 3, 72)
    assert td["q", "grip"].shape == (b, 2)
    assert td["q", "collision"].shape == (b, 2)
    assert td["features"].shape == (b, hidden)
    for key in [("q", "trans"), ("q", "rot"), ("q", "grip"), ("q", "collision"), "features"]:
        assert td[key].dtype == torch.float32
        assert torch.isfinite(td[key]).all()


@pytest.mark.parametrize("autocast", ["auto", "bfloat16"])
def test_cpu_config_forward_with_bf16_autocast(autocast):
    cfg = PolicyConfig.cpu(autocast=autocast)
    assert (cfg.voxel_size, cfg.patch_size, cfg.num_patches) == (32, 4, 512)
    assert (cfg.num_latents, cfg.latent_dim, cfg.depth, cfg.latent_heads, cfg.latent_dim_head) == (128, 128, 6, 4, 32)
    assert cfg.language == "token_embedding" and PolicyConfig.cpu().autocast == "auto"
    module = VoxelPolicyModule(VoxelPolicy(cfg))
    td = make_batch(batch=2, n=2048, voxel_size=32)
    _check_outputs(module(td), 2, 32, cfg.head_hidden)


def test_auto_autocast_follows_the_device(monkeypatch):
    from imanip.models import autocast as ac

    cpu = torch.device("cpu")
    monkeypatch.setattr(ac, "cpu_has_native_bf16", lambda: False)
    assert ac.autocast_dtype("auto", cpu) is None
    monkeypatch.setattr(ac, "cpu_has_native_bf16", lambda: True)
    assert ac.autocast_dtype("auto", cpu) is None  # bf16 did not ground the instruction (autocast.py)
    assert ac.autocast_dtype("bfloat16", cpu) == torch.bfloat16 and ac.autocast_dtype(None, cpu) is None


def test_paper_config_structure():
    cfg = PolicyConfig.paper()
    assert (cfg.voxel_size, cfg.patch_size, cfg.num_patches) == (100, 5, 8000)
    assert (cfg.num_latents, cfg.latent_dim, cfg.depth) == (2048, 512, 6)
    assert (cfg.latent_heads, cfg.latent_dim_head, cfg.cross_heads, cfg.cross_dim_head) == (8, 64, 1, 64)
    assert cfg.language == "clip" and cfg.lang_max_length == 77
    # CLIP ships no weights: build the same structure with a stand-in of CLIP's shape.
    policy = VoxelPolicy(cfg, language_encoder=TokenEmbeddingLanguageEncoder(512, 77))
    p = policy.perceiver
    assert p.latents.shape == (2048, 512)
    assert p.voxel_pos.shape == (8000, 128)
    assert p.lang_proj.weight.shape == (128, 512)
    assert len(p.blocks) == 6
    attn = p.blocks[0].attn
    assert (attn.heads, attn.dim_head) == (8, 64) and attn.to_q.base.weight.shape == (512, 512)
    assert (p.cross_attn.heads, p.cross_attn.dim_head) == (1, 64)
    assert policy.patchify.proj.weight.shape == (128, 128, 5, 5, 5)
    assert policy.decoder.up[0].weight.shape == (128, 64, 5, 5, 5)
    unet = sum(x.numel() for x in policy.voxel_encoder.parameters())
    assert 0.2e6 < unet < 0.5e6  # the paper's "compact 3D UNet, ~0.3M parameters"
    total = sum(x.numel() for x in policy.parameters())
    assert 30e6 < total < 45e6  # PerAct's size class (~32M) plus the UNet


def test_paper_config_without_clip_weights_explains():
    with pytest.raises(ValueError, match="clip_weights"):
        VoxelPolicy(PolicyConfig.paper())
    with pytest.raises(FileNotFoundError, match="CLIP weights file not found"):
        VoxelPolicy(PolicyConfig.paper(clip_weights="/nonexistent/RN50.pt"))


def test_paper_structured_tiny_forward():
    # paper(): V divisible into 5^3 patches, depth 6, 8 latent heads, 1 cross head, 77 CLIP-wide tokens.
    cfg = PolicyConfig.paper(
        voxel_size=20, unet_channels=(4, 8, 8), voxel_feat_dim=8, token_dim=16, proprio_hidden=16,
        num_latents=16, latent_dim=32, latent_dim_head=8, cross_dim_head=8, decoder_up_dim=8,
        decoder_dim=8, head_hidden=32, autocast=None,
    )  # fmt: skip
    module = VoxelPolicyModule(VoxelPolicy(cfg, language_encoder=TokenEmbeddingLanguageEncoder(512, 77)))
    td = make_batch(batch=1, n=1024, voxel_size=20)
    _check_outputs(module(td), 1, 20, 32)


def test_unbatched_env_style_input_and_image_layout_colours():
    cfg = tiny_config()
    module = VoxelPolicyModule(VoxelPolicy(cfg)).eval()
    g = torch.Generator().manual_seed(0)
    lo, hi = torch.tensor(BOUNDS[:3]), torch.tensor(BOUNDS[3:])
    points = lo + torch.rand(8, 8, 3, generator=g) * (hi - lo)
    rgb = torch.randint(0, 256, (3, 8, 8), dtype=torch.uint8, generator=g)
    td = TensorDict(
        {"obs": {"points": points, "colors": rgb, "low_dim": torch.rand(4), "point_mask": torch.ones(8, 8, dtype=torch.bool)},
         "instruction": NonTensorData("pick up the cube")},
        batch_size=[],
    )  # fmt: skip
    out = module(td)
    assert out["q", "trans"].shape == (16, 16, 16) and out["q", "rot"].shape == (3, 72)
    # The same sample batched, colours per point as floats: the same logits.
    batched = TensorDict(
        {"obs": {"points": points[None], "colors": rgb.permute(1, 2, 0)[None].float() / 255, "low_dim": td["obs", "low_dim"][None]},
         "instruction": ["pick up the cube"]},
        batch_size=[1],
    )  # fmt: skip
    torch.testing.assert_close(module(batched)["q", "trans"][0], out["q", "trans"])


def test_bad_inputs_raise_clear_errors():
    cfg = tiny_config()
    module = VoxelPolicyModule(VoxelPolicy(cfg))
    td = make_batch(batch=2)
    with pytest.raises(ValueError, match=r"missing key \('obs', 'points'\)"):
        module(td.exclude(("obs", "points")))
    with pytest.raises(ValueError, match="missing key 'instruction'"):
        module(td.exclude("instruction"))
    bad = td.clone()
    bad["obs", "low_dim"] = torch.zeros(2, 7)
    with pytest.raises(ValueError, match=r"'low_dim'\)? must be \(2, 4\), got \(2, 7\)"):
        module(bad)
    bad = td.clone()
    bad["obs"] = TensorDict({**td["obs"].to_dict(), "colors": torch.zeros(2, 100, 3)}, batch_size=[2])
    with pytest.raises(ValueError, match="colors"):
        module(bad)
    bad = td.exclude("instruction")
    bad["instruction"] = NonTensorData(123)
    with pytest.raises(ValueError, match="instruction"):
        module(bad)
    with pytest.raises(ValueError, match="voxel_size"):
        tiny_config(voxel_size=18).validate()


def test_decode_action_returns_voxel_centre_and_bins():
    cfg = tiny_config()
    b, v = 2, cfg.voxel_size
    td = TensorDict(
        {"q": {"trans": torch.zeros(b, v, v, v), "rot": torch.zeros(b, 3, 72), "grip": torch.tensor([[0.0, 1.0], [1.0, 0.0]]),
               "collision": torch.tensor([[1.0, 0.0], [0.0, 1.0]])}},
        batch_size=[b],
    )  # fmt: skip
    td["q", "trans"][0, 3, 4, 5] = 10.0
    td["q", "trans"][1, 15, 0, 7] = 10.0
    td["q", "rot"][:, :, 36] = 5.0  # identity rotation
    out = decode_action(td, cfg.scene_bounds)
    assert out["trans_idx"].tolist() == [[3, 4, 5], [15, 0, 7]]
    assert out["gripper_open"].tolist() == [True, False]
    assert out["ignore_collision"].tolist() == [False, True]
    assert quaternion_geodesic_deg(out["quaternion"], torch.tensor([1.0, 0, 0, 0])).max() < 1e-3
    # Encoding the decoded pose gives the same indices back.
    enc = encode_keyframe_action(out["position"], out["quaternion"], out["gripper_open"], out["ignore_collision"],
                                 cfg.scene_bounds, v)  # fmt: skip
    assert torch.equal(enc["trans_idx"], out["trans_idx"]) and torch.equal(enc["rot_idx"], out["rot_idx"])
    assert enc["grip"].tolist() == [1, 0]
    assert as_env_action(out).shape == (b, 9)
    with pytest.raises(ValueError, match="missing key"):
        decode_action(td.exclude(("q", "rot")), cfg.scene_bounds)


def test_config_is_a_frozen_dataclass():
    cfg = PolicyConfig.cpu()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.voxel_size = 3
    assert dataclasses.replace(cfg, voxel_size=48).voxel_size == 48


def test_decode_action_on_an_unbatched_step():
    cfg = tiny_config()
    module = VoxelPolicyModule(VoxelPolicy(cfg)).eval()
    td = make_batch(batch=1)[0]
    out = decode_action(module(td), cfg.scene_bounds)
    assert out.batch_size == () and out["position"].shape == (3,) and out["quaternion"].shape == (4,)
    assert as_env_action(out).shape == (9,)


def test_offset_head_moves_the_decoded_position_inside_its_voxel():
    cfg = tiny_config()
    assert cfg.offset_head and not PolicyConfig.paper().offset_head
    b, v = 2, cfg.voxel_size
    td = TensorDict(
        {"q": {"trans": torch.zeros(b, v, v, v), "rot": torch.zeros(b, 3, 72), "grip": torch.zeros(b, 2),
               "collision": torch.zeros(b, 2), "offset": torch.zeros(b, 3, v, v, v)}},
        batch_size=[b],
    )  # fmt: skip
    td["q", "trans"][0, 3, 4, 5] = 10.0
    td["q", "trans"][1, 8, 8, 8] = 10.0
    td["q", "offset"][0, :, 3, 4, 5] = torch.tensor([0.25, -0.25, 0.0])
    td["q", "offset"][1, :, 8, 8, 8] = torch.tensor([2.0, -2.0, 0.1])  # out of range: clamped to the voxel
    centre = decode_action(td.exclude(("q", "offset")), cfg.scene_bounds)["position"]
    moved = decode_action(td, cfg.scene_bounds)["position"]
    size = (torch.tensor(cfg.scene_bounds[3:]) - torch.tensor(cfg.scene_bounds[:3])) / v
    torch.testing.assert_close(moved - centre, torch.stack([torch.tensor([0.25, -0.25, 0.0]),
                                                          torch.tensor([0.5, -0.5, 0.1])]) * size)
    # Still inside the argmax voxel: encoding gives the same index back.
    assert torch.equal(point_to_voxel_index(moved[:1], cfg.scene_bounds, v), torch.tensor([[3, 4, 5]]))
    module = VoxelPolicyModule(VoxelPolicy(cfg)).eval()
    out = module(make_batch(batch=2))
    assert out["q", "offset"].shape == (2, 3, v, v, v)
    no_head = VoxelPolicyModule(VoxelPolicy(tiny_config(offset_head=False))).eval()
    assert ("q", "offset") not in no_head(make_batch(batch=2)).keys(include_nested=True)


def test_per_voxel_stem_and_fusion_build_run_and_are_checked():
    """The lean layout (one UNet level, 1^3 stem and fusion) changes those convolutions only."""
    cfg = tiny_config(unet_channels=(8,), stem_kernel=1, fuse_kernel=1)
    policy = VoxelPolicy(cfg)
    assert policy.voxel_encoder.stem[0].kernel_size == (1, 1, 1) and policy.decoder.fuse[0].kernel_size == (1, 1, 1)
    assert len(policy.voxel_encoder.down) == 0 and len(policy.voxel_encoder.up) == 0
    _check_outputs(VoxelPolicyModule(policy)(make_batch(batch=2)), 2, cfg.voxel_size, cfg.head_hidden)
    default = VoxelPolicy(tiny_config())
    assert default.voxel_encoder.stem[0].kernel_size == (3, 3, 3) and default.decoder.fuse[0].kernel_size == (3, 3, 3)
    for name, bad in (("stem_kernel", 2), ("fuse_kernel", 0)):
        with pytest.raises(ValueError, match=f"{name} must be a positive odd int"):
            tiny_config(**{name: bad}).validate()


def test_summed_skip_features_halve_the_fusions_input_and_are_checked():
    """skip_fusion='sum': both up paths add the skip features of their level, so the two
    full-resolution fusions read as many channels as one side has, not both sides'."""
    cfg = tiny_config(skip_fusion="sum", decoder_up_dim=8)
    policy = VoxelPolicy(cfg)
    assert policy.voxel_encoder.up[0].fuse[0].in_channels == cfg.unet_channels[0]
    assert policy.decoder.fuse[0].in_channels == cfg.voxel_feat_dim
    default = VoxelPolicy(tiny_config(decoder_up_dim=8))
    assert default.voxel_encoder.up[0].fuse[0].in_channels == 2 * cfg.unet_channels[0]
    assert default.decoder.fuse[0].in_channels == 2 * cfg.voxel_feat_dim
    _check_outputs(VoxelPolicyModule(policy)(make_batch(batch=2)), 2, cfg.voxel_size, cfg.head_hidden)
    with pytest.raises(ValueError, match="skip_fusion must be one of"):
        tiny_config(skip_fusion="max").validate()
    with pytest.raises(ValueError, match="decoder_up_dim .* must equal voxel_feat_dim"):
        tiny_config(skip_fusion="sum", decoder_up_dim=4).validate()

"""The pooled instruction reaches every voxel token and the decoder's features."""

import pytest
import torch
from model_helpers import tiny_config

from imanip.models import VoxelPolicy
from imanip.models.conditioning import LanguageFiLM, pooled_language
from imanip.models.voxelizer import NUM_VOXEL_CHANNELS
from imanip.training.checkpoint import build_policy, policy_state


def test_pooling_ignores_padding_positions():
    tokens = torch.randn(2, 5, 4)
    pad = torch.tensor([[False, False, True, True, True], [False, False, False, False, True]])
    noisy = tokens.clone()
    noisy[pad] = 1e6
    pooled = pooled_language(noisy, pad)
    assert torch.allclose(pooled[0], tokens[0, :2].mean(0))
    assert torch.allclose(pooled[1], tokens[1, :4].mean(0))
    with pytest.raises(ValueError, match="pooled_language"):
        pooled_language(tokens, pad[:, :3])


def test_film_starts_as_the_identity_and_then_depends_on_the_instruction():
    film = LanguageFiLM(6, 3)
    x = torch.randn(2, 3, 4, 4, 4).contiguous(memory_format=torch.channels_last_3d)
    lang = torch.randn(2, 6)
    assert torch.equal(film(x, lang), x)
    torch.nn.init.normal_(film.proj.weight)
    a, b = film(x, lang), film(x, -lang)
    assert not torch.allclose(a, b)
    # one scale and one shift per sample and channel: the map is affine in x
    gamma, beta = film.coefficients(lang)
    assert torch.allclose(a, x * (1 + gamma[:, :, None, None, None]) + beta[:, :, None, None, None], atol=1e-6)
    with pytest.raises(ValueError, match="LanguageFiLM: features must be"):
        film(torch.randn(2, 4, 4, 4, 4), lang)


def _outputs(policy, instruction):
    g = torch.Generator().manual_seed(0)
    v = policy.config.voxel_size
    grid = torch.rand(1, NUM_VOXEL_CHANNELS, v, v, v, generator=g)
    low_dim = torch.rand(1, policy.config.proprio_dim, generator=g)
    with torch.no_grad():
        return policy.forward_grid(grid, low_dim, [instruction])


def test_the_instruction_moves_the_translation_logits_through_both_routes():
    policy = VoxelPolicy(tiny_config(language_film=True, input_dropout=0.0, attn_dropout=0.0)).eval()
    assert policy.perceiver.language_bias is not None and policy.decoder.language_film is not None
    # the voxel-token route alone (the FiLM starts as the identity)
    a, b = _outputs(policy, "turn left tap"), _outputs(policy, "turn right tap")
    assert (a["trans"] - b["trans"]).abs().max() > 1e-4
    groups = policy.parameter_groups()
    named = {n for n, _ in groups["perceiver"]} | {n for n, _ in groups["decoder"]}
    assert {"perceiver.language_bias.proj.weight", "decoder.language_film.proj.weight"} <= named


def test_the_paper_size_and_old_checkpoints_take_the_cross_attention_route_only():
    from imanip.models import PolicyConfig

    assert not PolicyConfig.paper().language_film and PolicyConfig.cpu().language_film
    assert not PolicyConfig.cpu(language_film=False).language_film
    policy = VoxelPolicy(tiny_config(language_film=False))
    assert policy.perceiver.language_bias is None and policy.decoder.language_film is None
    state = policy_state(policy)
    del state["config"]["language_film"]  # written before the field existed
    rebuilt = build_policy(state)
    assert not rebuilt.policy.config.language_film


def test_encoder_film_starts_as_the_identity_and_is_trained_with_the_encoder():
    plain = VoxelPolicy(tiny_config(language_film=True, input_dropout=0.0, attn_dropout=0.0)).eval()
    torch.manual_seed(0)
    conditioned = VoxelPolicy(tiny_config(language_film=True, encoder_film=True, input_dropout=0.0,
                                          attn_dropout=0.0)).eval()
    # the same weights everywhere else: the new layers start at zero, so the outputs agree
    missing, unexpected = conditioned.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and missing and all(".film." in name for name in missing)
    for instruction in ("turn left tap", "turn right tap"):
        a, b = _outputs(plain, instruction), _outputs(conditioned, instruction)
        assert torch.allclose(a["trans"], b["trans"], atol=1e-5)
    # one FiLM per UNet block (stem, each level down and up), in the encoder's group
    levels = len(conditioned.config.unet_channels)
    assert len(conditioned.voxel_encoder.film) == 2 * levels - 1
    encoder = {n for n, _ in conditioned.parameter_groups()["encoder"]}
    assert {n for n, _ in conditioned.named_parameters() if ".film." in n} <= encoder
    # once trained, the encoder's own features depend on the instruction
    for film in conditioned.voxel_encoder.film:
        torch.nn.init.normal_(film.proj.weight, std=0.1)
    grid = torch.rand(1, NUM_VOXEL_CHANNELS, *[conditioned.config.voxel_size] * 3)
    lang = torch.randn(2, conditioned.language_encoder.dim)
    with torch.no_grad():
        feats = conditioned.voxel_encoder(grid.expand(2, -1, -1, -1, -1), lang)
    assert not torch.allclose(feats[0], feats[1])
    with pytest.raises(ValueError, match="needs the pooled instruction"):
        conditioned.voxel_encoder(grid)


def test_encoder_film_off_builds_the_same_model_as_before():
    torch.manual_seed(0)
    a = VoxelPolicy(tiny_config(language_film=True))
    torch.manual_seed(0)
    b = VoxelPolicy(tiny_config(language_film=True, encoder_film=False))
    assert a.voxel_encoder.film is None
    sa, sb = a.state_dict(), b.state_dict()
    assert list(sa) == list(sb) and all(torch.equal(sa[k], sb[k]) for k in sa)
    state = policy_state(a)
    del state["config"]["encoder_film"]  # a checkpoint written before the field existed
    assert build_policy(state).policy.voxel_encoder.film is None

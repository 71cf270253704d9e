"""Small synthetic inputs for the model tests: nothing here needs a simulator."""

import torch
from tensordict import TensorDict

from imanip.models import PolicyConfig

BOUNDS = (-0.32, -0.32, -0.01, 0.32, 0.32, 0.63)


def tiny_config(**overrides) -> PolicyConfig:
    """Every structural part of the cpu() configuration, at toy sizes and in fp32."""
    base = dict(
        scene_bounds=BOUNDS,
        voxel_size=16,
        patch_size=4,
        unet_channels=(8, 16),
        voxel_feat_dim=8,
        token_dim=32,
        proprio_hidden=32,
        lang_dim=32,
        lang_max_length=8,
        lang_vocab_size=256,
        num_latents=16,
        latent_dim=32,
        depth=2,
        latent_heads=2,
        latent_dim_head=16,
        cross_heads=1,
        cross_dim_head=16,
        decoder_up_dim=8,
        decoder_dim=8,
        head_hidden=64,
        prompt_length=4,
        extension_dim=4,
        autocast=None,
    )
    base.update(overrides)
    return PolicyConfig.cpu(**base)


def random_cloud(batch: int, n: int, generator: torch.Generator, bounds=BOUNDS):
    lo, hi = torch.tensor(bounds[:3]), torch.tensor(bounds[3:])
    points = lo + torch.rand(batch, n, 3, generator=generator) * (hi - lo)
    colors = torch.rand(batch, n, 3, generator=generator)
    return points, colors


def make_batch(batch: int = 2, n: int = 512, voxel_size: int = 16, proprio_dim: int = 4, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    points, colors = random_cloud(batch, n, g)
    words = ["pick up the cube", "open the top drawer", "push the red button", "stack blocks"]
    trans_idx = torch.randint(0, voxel_size, (batch, 3), generator=g)
    lo, hi = torch.tensor(BOUNDS[:3]), torch.tensor(BOUNDS[3:])
    # A continuous target somewhere inside its voxel, for the offset head.
    position = lo + (trans_idx + torch.rand(batch, 3, generator=g)) * (hi - lo) / voxel_size
    return TensorDict(
        {
            "obs": {"points": points, "colors": colors, "low_dim": torch.rand(batch, proprio_dim, generator=g)},
            "instruction": [words[i % len(words)] for i in range(batch)],
            "action": {
                "trans_idx": trans_idx,
                "position": position,
                "rot_idx": torch.randint(0, 72, (batch, 3), generator=g),
                "grip": torch.randint(0, 2, (batch,), generator=g),
                "collision": torch.randint(0, 2, (batch,), generator=g),
            },
        },
        batch_size=[batch],
    )

"""The policy's configuration, with the two named sizes the project uses.

Both sizes keep every structural part (UNet voxel encoder, patch tokens, language,
proprio, latents with extendable self-attention, prompts, latent decoder, the four
heads); they differ in sizes, in the language encoder, and in two options the ``cpu``
size turns on: the sub-voxel offset head and the instruction's short routes
(``language_film``).

* :meth:`PolicyConfig.paper` - the iManip / PerAct size: a 100^3 grid, 5^3 patches
  (8000 tokens), 2048 x 512 latents, depth 6, 8 x 64 latent heads, 1 x 64 cross head,
  CLIP RN50 language tokens (77 x 512). The input tokens are 128 wide (PerAct's
  ``im_channels * 2``); 512 is the width of the CLIP tokens they are projected from.
* :meth:`PolicyConfig.cpu` - the size that trains on two CPU cores: a 32^3 grid, 4^3
  patches (512 tokens), 128 x 128 latents, depth 6, 4 x 32 latent heads, the offline
  token-embedding language encoder, float32 on CPUs and bf16 autocast on GPUs (``autocast="auto"``;
  bf16 on a CPU did not ground the instruction, :mod:`imanip.models.autocast`), and the
  instruction's short routes (``language_film``).

Four choices differ from PerAct in both sizes, each for a reason measured on the ``cpu``
size (docs/results.md, ``benchmarks/learning.py``; the ``paper`` size could not be trained
here, so it takes them on that evidence): GroupNorm in the 3D convolutions
(``conv_norm``), the standardised proprioception fed to the heads' MLP
(``proprio_to_heads``), a LayerNorm on that MLP's output (``head_norm``) and the features
at the target voxel read by that MLP (``local_features``). Without the first three the
``cpu`` size could not fit even one demo; ``conv_norm=None, proprio_to_heads=False,
head_norm=False, local_features=False, language_film=False`` is PerAct's own architecture.

Use ``dataclasses.replace(cfg, ...)`` for variants (the scene bounds, above all).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional, Tuple

from .rotation import num_rotation_bins
from .voxel_encoder import CONV_NORMS, SKIP_FUSIONS
from .voxelizer import bounds_tuple

LANGUAGE_ENCODERS = ("token_embedding", "sentence_transformer", "clip")
#: ``"auto"``: bf16 where the device computes it natively, full precision elsewhere
AUTOCAST_DTYPES = (None, "auto", "bfloat16", "float16")

# The environment's default workspace (imanip.envs.SceneBounds): a 0.64 m box over the
# ManiSkill table top, so a 32^3 grid has 2 cm voxels.
DEFAULT_SCENE_BOUNDS = (-0.32, -0.32, -0.01, 0.32, 0.32, 0.63)


@dataclass(frozen=True)
class PolicyConfig:
    # scene and grid
    scene_bounds: Tuple[float, float, float, float, float, float] = DEFAULT_SCENE_BOUNDS
    voxel_size: int = 32
    patch_size: int = 4
    # voxel encoder (UNet): widths per level, and its output width at full resolution
    unet_channels: Tuple[int, ...] = (16, 32)
    voxel_feat_dim: int = 16
    # kernels of the two full-resolution convolutions: the UNet's stem and the decoder's
    # fusion of the upsampled tokens with the UNet's features (1: per voxel, as PerAct's stem;
    # the full-resolution 3^3 convolutions are most of a CPU training step)
    stem_kernel: int = 3
    fuse_kernel: int = 3
    # how an up path meets the skip features of its level before the fusion convolution
    # (the UNet's up path and the decoder's): "concat" (U-Net's, PerAct's decoder) or "sum"
    # (half the fusion's input channels; the decoder's then needs decoder_up_dim == voxel_feat_dim)
    skip_fusion: str = "concat"
    # normalisation after each 3x3x3 convolution (UNet and decoder fusion): "group" or
    # None (PerAct's). GroupNorm learned translation ~4x faster here (docs/results.md).
    conv_norm: Optional[str] = "group"
    # input tokens
    token_dim: int = 64
    proprio_dim: int = 4
    proprio_hidden: int = 64
    # language
    language: str = "token_embedding"
    lang_dim: int = 64  # token-embedding width; the frozen encoders bring their own
    lang_max_length: int = 16
    lang_vocab_size: int = 4096
    clip_weights: Optional[str] = None
    clip_model: str = "RN50"
    sentence_transformer_path: Optional[str] = None
    # latents
    num_latents: int = 128
    latent_dim: int = 128
    depth: int = 6
    latent_heads: int = 4
    latent_dim_head: int = 32
    cross_heads: int = 1
    cross_dim_head: int = 32
    ff_mult: int = 4
    # dropout (PerAct's)
    input_dropout: float = 0.1
    attn_dropout: float = 0.1
    decoder_dropout: float = 0.0
    # decoder
    decoder_up_dim: int = 16
    decoder_dim: int = 16
    head_hidden: int = 128
    rotation_resolution: float = 5.0
    # The standardised proprioception also feeds the rotation/gripper/collision MLP
    # directly (not only through the Perceiver), and a LayerNorm closes that MLP: without
    # both, those heads stayed at their label priors (docs/results.md).
    proprio_to_heads: bool = True
    head_norm: bool = True
    # The heads' MLP also reads the features at the target voxel (the demonstrated one in
    # training, the heatmap's argmax otherwise) and its patch token: on the five base
    # skills, all-heads match 0.37 instead of 0.30 on held-out demos at 1500 steps.
    local_features: bool = True
    # The instruction, pooled over its tokens, added to every voxel token and modulating the
    # decoder's fused features (FiLM; imanip.models.conditioning). On in the cpu size: with
    # PerAct's route alone (the input cross-attention) the cpu model could not tell apart two
    # demos of one scene that differ only in their instruction (600 steps), with it they
    # separate within 200 (docs/results.md). The paper size keeps PerAct's route, which
    # grounds CLIP tokens over PerAct's 600k steps; that is untested here.
    language_film: bool = False
    # The pooled instruction also scales and shifts every level of the voxel UNet (FiLM,
    # zero at the start; imanip.models.voxel_encoder), so the choice of object can be made
    # where the object's voxels are rather than only in the decoder's final readout.
    encoder_film: bool = False
    # A sub-voxel offset per voxel (3 channels beside the translation logits), read at the
    # argmax voxel: the position is no longer snapped to a voxel centre (up to half a
    # voxel per axis, 1 cm at 32^3). Not in PerAct; the paper size keeps it off.
    offset_head: bool = True
    # The proprioception's last feature, the timestep (keyframes passed), read or not (it is
    # then held at 0 after standardisation). PerAct reads it. Without it the phase of a task
    # has to come from the scene and the gripper: a first keyframe that misses its handle then
    # looks like a frame on the way to it, not like the step after it.
    timestep_input: bool = True
    # iManip growth defaults
    prompt_length: int = 16
    extension_dim: int = 8
    # numerics
    autocast: Optional[str] = "auto"
    # 3D convolutions on channels-last tensors run ~1.5x faster with oneDNN (CPU) and
    # cuDNN; the layout changes no value.
    channels_last: bool = True

    def __post_init__(self):
        # Accept any box (a list, a tensor, the environment's SceneBounds); store floats.
        object.__setattr__(self, "scene_bounds", bounds_tuple(self.scene_bounds))
        object.__setattr__(self, "unet_channels", tuple(int(c) for c in self.unet_channels))

    # -- named sizes ----------------------------------------------------------------
    @classmethod
    def cpu(cls, **overrides) -> "PolicyConfig":
        return dataclasses.replace(cls(language_film=True), **overrides)

    @classmethod
    def paper(cls, **overrides) -> "PolicyConfig":
        base = cls(
            voxel_size=100,
            patch_size=5,
            unet_channels=(16, 32, 64),
            voxel_feat_dim=128,
            token_dim=128,
            proprio_hidden=128,
            language="clip",
            lang_dim=512,
            lang_max_length=77,
            num_latents=2048,
            latent_dim=512,
            depth=6,
            latent_heads=8,
            latent_dim_head=64,
            cross_heads=1,
            cross_dim_head=64,
            decoder_up_dim=64,
            decoder_dim=64,
            head_hidden=256,
            offset_head=False,
        )
        return dataclasses.replace(base, **overrides)

    # -- derived ---------------------------------------------------------------------
    @property
    def grid_patches(self) -> int:
        return self.voxel_size // self.patch_size

    @property
    def num_patches(self) -> int:
        return self.grid_patches**3

    @property
    def rotation_bins(self) -> int:
        return num_rotation_bins(self.rotation_resolution)

    def validate(self) -> "PolicyConfig":
        def fail(msg: str):
            raise ValueError(f"PolicyConfig: {msg}")

        if len(self.scene_bounds) != 6:
            fail(f"scene_bounds needs 6 values, got {len(self.scene_bounds)}")
        lo, hi = self.scene_bounds[:3], self.scene_bounds[3:]
        if not all(h > l for l, h in zip(lo, hi)):
            fail(f"scene_bounds: each max must exceed its min, got {self.scene_bounds}")
        if self.voxel_size < 1 or self.patch_size < 1 or self.voxel_size % self.patch_size:
            fail(f"voxel_size ({self.voxel_size}) must be a positive multiple of patch_size ({self.patch_size})")
        if self.language not in LANGUAGE_ENCODERS:
            fail(f"language must be one of {LANGUAGE_ENCODERS}, got {self.language!r}")

        if self.conv_norm not in CONV_NORMS:
            fail(f"conv_norm must be {' or '.join(repr(n) for n in CONV_NORMS)}, got {self.conv_norm!r}")
        if self.autocast not in AUTOCAST_DTYPES:
            fail(f"autocast must be one of {AUTOCAST_DTYPES}, got {self.autocast!r}")
        if self.extension_dim % self.latent_heads:
            fail(f"extension_dim ({self.extension_dim}) must be divisible by latent_heads ({self.latent_heads})")
        for name in (
            "token_dim", "proprio_dim", "lang_dim", "lang_max_length", "num_latents", "latent_dim", "depth",
            "latent_heads", "latent_dim_head", "cross_heads", "cross_dim_head", "voxel_feat_dim",
            "decoder_up_dim", "decoder_dim", "head_hidden", "prompt_length",
        ):  # fmt: skip
            value = getattr(self, name)
            if int(value) != value or value < 1:
                fail(f"{name} must be a positive int, got {value!r}")
        if not self.unet_channels:
            fail("unet_channels must name at least one level")
        for name in ("stem_kernel", "fuse_kernel"):
            value = getattr(self, name)
            if int(value) != value or value < 1 or value % 2 == 0:
                fail(f"{name} must be a positive odd int (1, 3, ...), got {value!r}")
        if self.skip_fusion not in SKIP_FUSIONS:
            fail(f"skip_fusion must be one of {SKIP_FUSIONS}, got {self.skip_fusion!r}")
        if self.skip_fusion == "sum" and self.decoder_up_dim != self.voxel_feat_dim:
            fail(f"skip_fusion='sum' adds the decoder's up-sampled tokens to the voxel features, so decoder_up_dim "
                 f"({self.decoder_up_dim}) must equal voxel_feat_dim ({self.voxel_feat_dim})")
        self.rotation_bins  # raises for a resolution that does not divide 360
        return self

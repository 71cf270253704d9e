"""The voxel encoder: a compact 3D convolutional UNet over the 10-channel grid."""

from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import Tensor, nn

from .conditioning import LanguageFiLM
from .conv import Conv3d, ConvTranspose3d, channels_last

# PerAct's convolutions use leaky ReLU and no normalisation. Without it the stacks here
# learned translation about four times slower (benchmarks/learning.py, docs/results.md),
# so GroupNorm is the default: it keeps no running statistics, so a frozen encoder
# still computes exactly what it computed when it was frozen (BatchNorm would drift).
_SLOPE = 0.02
CONV_NORMS = (None, "group")
#: how an up path meets its level's skip features: concatenated, or added (half the fusion's input)
SKIP_FUSIONS = ("concat", "sum")


def group_count(channels: int) -> int:
    """Groups of (at least) two channels, at most eight groups."""
    return max(1, min(8, channels // 2))


class GroupNorm3d(nn.GroupNorm):
    """``nn.GroupNorm`` (same parameters and state dict) that runs a channels-last 3D input
    in bf16/fp16 on a contiguous copy and hands back channels-last: PyTorch's CPU kernel for
    channels-last bf16 input was 2.5-3x slower than the round trip (benchmarks/train_step.py).
    In float32 the copies buy nothing: one A/B on real batches timed the step 0.84x without
    them, ``benchmarks/train_step.py`` 1.0x (docs/results.md)."""

    #: input dtypes normalised on a contiguous copy (benchmarks/train_step.py times both ways)
    round_trip_dtypes = (torch.bfloat16, torch.float16)

    def forward(self, x: Tensor) -> Tensor:
        if x.dim() == 5 and x.dtype in self.round_trip_dtypes and channels_last(x):
            return super().forward(x.contiguous()).contiguous(memory_format=torch.channels_last_3d)
        return super().forward(x)


def conv3d_block(cin: int, cout: int, kernel: int = 3, stride: int = 1, norm: Optional[str] = None) -> nn.Sequential:
    if norm not in CONV_NORMS:
        raise ValueError(f"conv3d_block: norm must be one of {CONV_NORMS}, got {norm!r}")
    layers = [Conv3d(cin, cout, kernel, stride=stride, padding=kernel // 2)]
    if norm == "group":
        layers.append(GroupNorm3d(group_count(cout), cout))
    layers.append(nn.LeakyReLU(_SLOPE, inplace=True))
    return nn.Sequential(*layers)


def fused_width(up: int, skip: int, how: str, owner: str) -> int:
    """The fusion's input channels after :func:`fuse_skip`; an unknown way, or a sum of
    unequal widths, is refused naming ``owner``."""
    if how not in SKIP_FUSIONS or (how == "sum" and up != skip):
        raise ValueError(f"{owner}: skip_fusion must be one of {SKIP_FUSIONS} ('sum' of equal widths), "
                         f"got {how!r} with widths {up} (up) and {skip} (skip)")
    return up if how == "sum" else up + skip


def fuse_skip(x: Tensor, skip: Tensor, how: str) -> Tensor:
    """The up path's features and the skip features of the same level, as the fusion reads them."""
    return x + skip.to(x.dtype) if how == "sum" else torch.cat([x, skip.to(x.dtype)], dim=1)


class _Up(nn.Module):
    """Double the resolution, then fuse with the skip features of that level."""

    def __init__(self, cin: int, cskip: int, cout: int, norm: Optional[str] = None, skip_fusion: str = "concat"):
        super().__init__()
        self.skip_fusion = skip_fusion
        self.up = ConvTranspose3d(cin, cskip, kernel_size=3, stride=2, padding=1)
        self.act = nn.LeakyReLU(_SLOPE, inplace=True)
        self.fuse = conv3d_block(fused_width(cskip, cskip, skip_fusion, "VoxelUNet3D"), cout, norm=norm)

    def forward(self, x: Tensor, skip: Tensor) -> Tensor:
        # output_size resolves odd sizes (e.g. 25 -> 13 -> 25) exactly.
        x = self.act(self.up(x, output_size=skip.shape[-3:]))
        return self.fuse(fuse_skip(x, skip, self.skip_fusion))


class VoxelUNet3D(nn.Module):
    """(B, in_channels, V, V, V) -> (B, out_channels, V, V, V).

    ``channels`` gives the width of each level, the first at full resolution and each
    further one at half the previous resolution; any V works (odd sizes included).
    ``norm="group"`` puts a GroupNorm after every 3x3x3 convolution. ``stem_kernel`` is the
    full-resolution stem's kernel (1: PerAct's per-voxel stem).

    With ``language_dim`` every level's features, on the way down and on the way up, are
    scaled and shifted by the pooled instruction (:class:`LanguageFiLM`, zero at the
    start), as CLIPort conditions its decoder: the encoder can then pick out "the cyan
    jar" where the voxels are, and the coarser levels carry that choice to the empty
    voxels around it (the keyframe above an item), instead of leaving the whole choice to
    a per-channel readout at the end.
    """

    def __init__(self, in_channels: int = 10, channels: Sequence[int] = (16, 32, 64), out_channels: int = 64,
                 norm: Optional[str] = None, language_dim: int = 0, stem_kernel: int = 3,
                 skip_fusion: str = "concat"):
        super().__init__()
        channels = [int(c) for c in channels]
        if not channels:
            raise ValueError("VoxelUNet3D: channels must name at least one level")
        self.in_channels = in_channels
        self.out_channels = out_channels
        if stem_kernel < 1 or stem_kernel % 2 == 0:
            raise ValueError(f"VoxelUNet3D: stem_kernel must be a positive odd int, got {stem_kernel!r}")
        self.stem = conv3d_block(in_channels, channels[0], kernel=stem_kernel, norm=norm)
        self.down = nn.ModuleList(
            nn.Sequential(conv3d_block(channels[i - 1], channels[i], stride=2, norm=norm),
                          conv3d_block(channels[i], channels[i], norm=norm))
            for i in range(1, len(channels))
        )
        self.up = nn.ModuleList(
            _Up(channels[i], channels[i - 1], channels[i - 1], norm=norm, skip_fusion=skip_fusion)
            for i in range(len(channels) - 1, 0, -1)
        )
        self.head = nn.Sequential(Conv3d(channels[0], out_channels, 1), nn.LeakyReLU(_SLOPE, inplace=True))
        self.channels = channels
        self.language_dim = 0
        self.film = None
        if language_dim:
            self.condition_on_language(language_dim)

    def condition_on_language(self, language_dim: int) -> None:
        """Add the FiLM layers (zero at the start: the outputs stay what they were)."""
        if self.film is not None:
            raise ValueError("VoxelUNet3D: already conditioned on the instruction")
        if int(language_dim) < 1:
            raise ValueError(f"VoxelUNet3D: language_dim must be a positive int, got {language_dim!r}")
        self.language_dim = int(language_dim)
        c = self.channels
        # one per block output: the stem, each level down, each level up
        widths = c + [c[i - 1] for i in range(len(c) - 1, 0, -1)]
        self.film = nn.ModuleList(LanguageFiLM(self.language_dim, w) for w in widths)

    def forward(self, x: Tensor, language: Optional[Tensor] = None) -> Tensor:
        """``language`` (B, language_dim): the pooled instruction, needed with ``language_dim``."""
        if x.dim() != 5 or x.shape[1] != self.in_channels:
            raise ValueError(
                f"VoxelUNet3D: expected (B, {self.in_channels}, V, V, V), got {tuple(x.shape)}"
            )
        films = iter(self.film) if self.film is not None else None
        if films is not None and language is None:
            raise ValueError("VoxelUNet3D: built with language_dim, so forward needs the pooled instruction")

        def condition(h: Tensor) -> Tensor:
            return h if films is None else next(films)(h, language)

        x = condition(self.stem(x))
        skips = [x]
        for down in self.down:
            x = condition(down(x))
            skips.append(x)
        skips.pop()
        for up in self.up:
            x = condition(up(x, skips.pop()))
        return self.head(x)

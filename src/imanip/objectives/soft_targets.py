"""Gaussian-smoothed classification targets for the translation and rotation heads.

A one-hot target charges a voxel next to the demonstrated one as much as a voxel across
the table; a Gaussian around the label (RVT, Act3D and GNFactor train their heatmaps so)
tells the head that near misses are nearly right, which smooths the heatmap where 20
demos leave it spiky. The label stays the argmax of its target, so accuracy is read as
before. ``sigma`` is in voxels (translation) or bins (rotation); 0 keeps the one-hot.
"""

from __future__ import annotations

import torch

from ..models.voxelizer import flat_voxel_index


def check_sigma(sigma: float, what: str) -> float:
    """``sigma`` as a float, or a ValueError naming ``what`` for a negative or NaN one."""
    sigma = float(sigma)
    if not sigma >= 0.0:  # also rejects NaN
        raise ValueError(f"{what} must be >= 0 (0: one-hot targets), got {sigma!r}")
    return sigma


def gaussian_axis_weights(index: torch.Tensor, size: int, sigma: float) -> torch.Tensor:
    """(..., size) unnormalised Gaussian weights over the ``size`` cells of one axis,
    centred on the integer ``index`` (...)."""
    cells = torch.arange(size, device=index.device, dtype=torch.float32)
    d = cells - index.float().unsqueeze(-1)
    return torch.exp(-0.5 * (d / sigma) ** 2)


def voxel_target(trans_idx: torch.Tensor, v: int, sigma: float) -> torch.Tensor:
    """(B, v**3) distribution over the flattened grid (flattened as ``flat_voxel_index``:
    x slowest, z fastest): a separable Gaussian of ``sigma`` voxels around each
    (B, 3) index, normalised to sum to one."""
    sigma = check_sigma(sigma, "voxel_target: sigma")
    if trans_idx.dim() != 2 or trans_idx.shape[-1] != 3:
        raise ValueError(f"voxel_target: trans_idx must be (B, 3), got {tuple(trans_idx.shape)}")
    b = trans_idx.shape[0]
    if sigma == 0.0:
        return torch.nn.functional.one_hot(flat_voxel_index(trans_idx.long(), v), v ** 3).float()
    wx, wy, wz = (gaussian_axis_weights(trans_idx[:, a], v, sigma) for a in range(3))
    grid = wx[:, :, None, None] * wy[:, None, :, None] * wz[:, None, None, :]
    grid = grid.reshape(b, -1)
    return grid / grid.sum(-1, keepdim=True)


def circular_bin_target(rot_idx: torch.Tensor, bins: int, sigma: float) -> torch.Tensor:
    """(..., bins) distribution over Euler-angle bins: a Gaussian of ``sigma`` bins around
    each index in ``rot_idx`` (...), wrapped around the circle (bin 0 neighbours the
    last), normalised to sum to one."""
    sigma = check_sigma(sigma, "circular_bin_target: sigma")
    if sigma == 0.0:
        return torch.nn.functional.one_hot(rot_idx.long(), bins).float()
    cells = torch.arange(bins, device=rot_idx.device, dtype=torch.float32)
    d = (cells - rot_idx.float().unsqueeze(-1)).abs()
    d = torch.minimum(d, bins - d)
    w = torch.exp(-0.5 * (d / sigma) ** 2)
    return w / w.sum(-1, keepdim=True)

"""World-frame point clouds -> PerAct's 10-channel voxel grid, plus position <-> voxel helpers.

Grid layout: a tensor ``(B, C, V, V, V)`` whose three spatial dimensions are the world
x, y and z axes in that order, so voxel ``(i, j, k)`` covers
``[xmin + i*dx, xmin + (i+1)*dx) x [ymin + j*dy, ...) x [zmin + k*dz, ...)``.
The box is half-open: a point exactly on a max face is outside.

Channels (``VOXEL_CHANNELS``), every value in [0, 1]:

* 0-2 mean colour of the points in the voxel (rgb),
* 3-5 mean position of those points, normalised into the bounds,
* 6 occupancy (1 where at least one point fell),
* 7-9 the voxel's own index divided by ``V - 1``, filled in everywhere, occupied or
  not: it is the positional encoding that lets 3D convolutions know where they are.
"""

from __future__ import annotations

from typing import Optional, Sequence, Union

import torch
from torch import Tensor

VOXEL_CHANNELS = ("r", "g", "b", "x", "y", "z", "occupancy", "index_x", "index_y", "index_z")
NUM_VOXEL_CHANNELS = len(VOXEL_CHANNELS)

BoundsLike = Union[Sequence[float], Tensor]


def bounds_tuple(bounds) -> tuple:
    """Six floats from a sequence, a tensor, or a box object such as the environment's
    ``SceneBounds`` (``as_tuple()``, else ``low``/``high``)."""
    if hasattr(bounds, "as_tuple"):
        bounds = bounds.as_tuple()
    elif hasattr(bounds, "low") and hasattr(bounds, "high"):
        bounds = [*list(bounds.low), *list(bounds.high)]
    if isinstance(bounds, Tensor):
        bounds = bounds.reshape(-1).tolist()
    try:
        return tuple(float(x) for x in bounds)
    except TypeError:
        raise ValueError(f"bounds: expected 6 numbers (xmin, ymin, zmin, xmax, ymax, zmax), got {bounds!r}") from None


def as_bounds(bounds: BoundsLike, *, device=None, dtype=torch.float32) -> Tensor:
    """Bounds ``(xmin, ymin, zmin, xmax, ymax, zmax)`` as a (6,) tensor, validated."""
    bounds = bounds_tuple(bounds) if not isinstance(bounds, Tensor) else bounds
    b = torch.as_tensor(bounds, dtype=dtype, device=device).reshape(-1)
    if b.numel() != 6:
        raise ValueError(f"bounds: expected 6 values (xmin, ymin, zmin, xmax, ymax, zmax), got {b.numel()}")
    if not bool((b[3:] > b[:3]).all()):
        raise ValueError(f"bounds: each max must exceed its min, got {b.tolist()}")
    return b


def _check_voxel_size(voxel_size: int) -> int:
    if int(voxel_size) != voxel_size or voxel_size < 1:
        raise ValueError(f"voxel_size: expected a positive int, got {voxel_size!r}")
    return int(voxel_size)


def point_to_voxel_index(xyz: Tensor, bounds: BoundsLike, voxel_size: int) -> Tensor:
    """World positions (..., 3) -> voxel indices (..., 3) int64, clamped into the grid.

    Clamping means a position outside the bounds maps to the nearest border voxel; use
    :func:`points_in_bounds` first where that must be detected instead.
    """
    if xyz.shape[-1:] != (3,):
        raise ValueError(f"point_to_voxel_index: xyz must be (..., 3), got {tuple(xyz.shape)}")
    v = _check_voxel_size(voxel_size)
    b = as_bounds(bounds, device=xyz.device, dtype=torch.float64)
    rel = (xyz.to(torch.float64) - b[:3]) / (b[3:] - b[:3])
    return torch.floor(rel * v).clamp(0, v - 1).to(torch.int64)


def voxel_index_to_point(idx: Tensor, bounds: BoundsLike, voxel_size: int) -> Tensor:
    """Voxel indices (..., 3) -> world position (..., 3) float32 of the voxel centres."""
    if idx.shape[-1:] != (3,):
        raise ValueError(f"voxel_index_to_point: idx must be (..., 3), got {tuple(idx.shape)}")
    v = _check_voxel_size(voxel_size)
    b = as_bounds(bounds, device=idx.device, dtype=torch.float64)
    centre = b[:3] + (idx.to(torch.float64) + 0.5) * (b[3:] - b[:3]) / v
    return centre.to(torch.float32)


def voxel_offset(xyz: Tensor, idx: Tensor, bounds: BoundsLike, voxel_size: int) -> Tensor:
    """Where positions (..., 3) lie inside voxels ``idx`` (..., 3), in voxel units from the
    centre: (-0.5, 0.5) per axis inside the voxel, clamped to that range."""
    v = _check_voxel_size(voxel_size)
    b = as_bounds(bounds, device=xyz.device, dtype=torch.float64)
    rel = (xyz.to(torch.float64) - b[:3]) / (b[3:] - b[:3]) * v
    return (rel - idx.to(torch.float64) - 0.5).clamp(-0.5, 0.5).to(torch.float32)


def argmax_voxel(logits: Tensor) -> Tensor:
    """(B, V, V, V) scores -> (B, 3) long: the (i, j, k) of each sample's highest voxel."""
    b, v = logits.shape[0], logits.shape[-1]
    flat = logits.reshape(b, -1).argmax(dim=-1)
    return torch.stack([flat // (v * v), (flat // v) % v, flat % v], dim=-1)


def flat_voxel_index(ijk: Tensor, v: int) -> Tensor:
    """(..., 3) voxel indices -> (...) positions in the grid flattened (i, j, k) row-major,
    the order of ``reshape(-1)`` on a (V, V, V) grid."""
    return (ijk[..., 0] * v + ijk[..., 1]) * v + ijk[..., 2]


def gather_voxels(grid: Tensor, idx: Tensor) -> Tensor:
    """Per-voxel channels (B, C, V, V, V) at indices (B, 3) -> (B, C)."""
    b, c, v = grid.shape[0], grid.shape[1], grid.shape[-1]
    flat = flat_voxel_index(idx, v)
    return grid.reshape(b, c, -1).gather(2, flat.long().view(b, 1, 1).expand(b, c, 1)).squeeze(-1)


def points_in_bounds(xyz: Tensor, bounds: BoundsLike) -> Tensor:
    """(..., 3) -> (...) bool: finite and inside the half-open box."""
    b = as_bounds(bounds, device=xyz.device, dtype=xyz.dtype if xyz.is_floating_point() else torch.float32)
    inside = (xyz >= b[:3]) & (xyz < b[3:])
    return inside.all(-1) & torch.isfinite(xyz).all(-1)


def voxel_index_grid(voxel_size: int, *, device=None, dtype=torch.float32) -> Tensor:
    """(3, V, V, V): each voxel's own (i, j, k) divided by V - 1 (0 for V = 1)."""
    v = _check_voxel_size(voxel_size)
    axis = torch.arange(v, device=device, dtype=dtype) / max(v - 1, 1)
    return torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), dim=0)


def voxelize(
    points: Tensor,
    colors: Tensor,
    bounds: BoundsLike,
    voxel_size: int,
    mask: Optional[Tensor] = None,
    *,
    index_grid: Optional[Tensor] = None,
) -> Tensor:
    """Scatter a batch of point clouds into a ``(B, 10, V, V, V)`` grid (channels above).

    Args:
        points: (B, N, 3) world-frame positions.
        colors: (B, N, 3) colours in [0, 1] (float) or 0..255 (uint8).
        bounds: (xmin, ymin, zmin, xmax, ymax, zmax).
        voxel_size: V, voxels per side.
        mask: optional (B, N) bool, True for valid points.
        index_grid: a cached :func:`voxel_index_grid` (saves rebuilding it per call).

    Points outside the bounds, masked out, or with a non-finite position or colour are
    dropped. The scatter never branches on the data, so its cost is the same for any
    cloud of a given size.
    """
    if points.dim() != 3 or points.shape[-1] != 3:
        raise ValueError(f"voxelize: points must be (B, N, 3), got {tuple(points.shape)}")
    if colors.shape != points.shape:
        raise ValueError(f"voxelize: colors must match points {tuple(points.shape)}, got {tuple(colors.shape)}")
    if mask is not None and mask.shape != points.shape[:2]:
        raise ValueError(f"voxelize: mask must be {tuple(points.shape[:2])}, got {tuple(mask.shape)}")
    v = _check_voxel_size(voxel_size)
    device = points.device
    bsz, n, _ = points.shape
    b = as_bounds(bounds, device=device)
    if colors.dtype == torch.uint8:
        colors = colors.to(torch.float32) / 255.0
    points = points.to(torch.float32)
    colors = colors.to(torch.float32)

    rel = (points - b[:3]) / (b[3:] - b[:3])
    valid = ((rel >= 0) & (rel < 1)).all(-1) & torch.isfinite(colors).all(-1)
    # NaN compares false above, so non-finite positions are already invalid.
    if mask is not None:
        valid = valid & mask.to(torch.bool)
    valid_f = valid.unsqueeze(-1)
    # Invalid points become zero rows: they add nothing to voxel 0 and no NaN can leak.
    rel = torch.where(valid_f, rel, torch.zeros_like(rel))
    feats = torch.cat([torch.where(valid_f, colors, torch.zeros_like(colors)), rel, valid_f.to(torch.float32)], -1)

    ijk = torch.floor(rel * v).clamp_(0, v - 1).to(torch.int64)
    flat = flat_voxel_index(ijk, v) + torch.arange(bsz, device=device).unsqueeze(1) * (v**3)

    # One 1D index_add_ per channel: on CPU the row-wise (N, 7) form takes a contended
    # parallel path that is ~50x slower with two threads.
    sums = torch.zeros(7, bsz * v**3, device=device, dtype=torch.float32)
    flat = flat.reshape(-1)
    feats = feats.reshape(-1, 7).t()
    for c in range(7):
        sums[c].index_add_(0, flat, feats[c])
    sums = sums.view(7, bsz, v**3)
    count = sums[6]

    if index_grid is None:
        index_grid = voxel_index_grid(v, device=device)
    out = torch.empty(bsz, NUM_VOXEL_CHANNELS, v, v, v, device=device, dtype=torch.float32)
    flat_out = out.view(bsz, NUM_VOXEL_CHANNELS, v**3)
    flat_out[:, :6].copy_((sums[:6] / count.clamp(min=1.0)).transpose(0, 1))
    flat_out[:, 6].copy_(count > 0)
    out[:, 7:].copy_(index_grid.to(device=device, dtype=torch.float32).expand(bsz, -1, -1, -1, -1))
    return out


class Voxelizer(torch.nn.Module):
    """:func:`voxelize` with fixed bounds and size, caching the index channels.

    Holds no parameters; the index grid is a non-persistent buffer so it follows
    ``.to(device)`` without entering checkpoints.
    """

    def __init__(self, bounds: BoundsLike, voxel_size: int):
        super().__init__()
        self.voxel_size = _check_voxel_size(voxel_size)
        self.register_buffer("bounds", as_bounds(bounds), persistent=False)
        self.register_buffer("index_grid", voxel_index_grid(self.voxel_size), persistent=False)

    def forward(self, points: Tensor, colors: Tensor, mask: Optional[Tensor] = None) -> Tensor:
        return voxelize(points, colors, self.bounds, self.voxel_size, mask, index_grid=self.index_grid)

    def extra_repr(self) -> str:
        return f"voxel_size={self.voxel_size}, bounds={[round(x, 4) for x in self.bounds.tolist()]}"

import pytest
import torch

from imanip.models import (
    NUM_VOXEL_CHANNELS,
    Voxelizer,
    point_to_voxel_index,
    points_in_bounds,
    voxel_index_to_point,
    voxelize,
)

UNIT = (0.0, 0.0, 0.0, 1.0, 1.0, 1.0)


def test_hand_made_cloud_lands_in_expected_voxels():
    points = torch.tensor(
        [
            [0.10, 0.10, 0.10],  # voxel (0, 0, 0), red
            [0.20, 0.15, 0.05],  # voxel (0, 0, 0), blue
            [0.90, 0.60, 0.30],  # voxel (3, 2, 1), green
            [1.00, 0.50, 0.50],  # on the max face: outside
            [-0.10, 0.50, 0.50],  # below xmin: outside
            [float("nan"), 0.5, 0.5],  # invalid
            [0.60, 0.60, 0.60],  # masked out below
        ]
    ).unsqueeze(0)
    colors = torch.tensor(
        [[1, 0, 0], [0, 0, 1], [0, 1, 0], [1, 1, 1], [1, 1, 1], [1, 1, 1], [1, 1, 1]], dtype=torch.float32
    ).unsqueeze(0)
    mask = torch.tensor([[True, True, True, True, True, True, False]])
    grid = voxelize(points, colors, UNIT, 4, mask)
    assert grid.shape == (1, NUM_VOXEL_CHANNELS, 4, 4, 4)
    assert torch.isfinite(grid).all()

    v0 = grid[0, :, 0, 0, 0]
    torch.testing.assert_close(v0[:3], torch.tensor([0.5, 0.0, 0.5]))
    torch.testing.assert_close(v0[3:6], torch.tensor([0.15, 0.125, 0.075]))
    assert v0[6] == 1.0
    v1 = grid[0, :, 3, 2, 1]
    torch.testing.assert_close(v1[:3], torch.tensor([0.0, 1.0, 0.0]))
    torch.testing.assert_close(v1[3:6], torch.tensor([0.9, 0.6, 0.3]))
    torch.testing.assert_close(v1[7:], torch.tensor([1.0, 2 / 3, 1 / 3]))
    # Exactly two voxels are occupied: everything else was dropped.
    assert grid[0, 6].sum() == 2
    empty = grid[0, :7, 2, 2, 2]
    assert (empty == 0).all()


def test_batches_do_not_mix_and_uint8_colours():
    points = torch.tensor([[[0.1, 0.1, 0.1]], [[0.9, 0.9, 0.9]]])
    colors = torch.tensor([[[255, 0, 0]], [[0, 255, 0]]], dtype=torch.uint8)
    grid = Voxelizer(UNIT, 2)(points, colors)
    assert grid[0, 6, 0, 0, 0] == 1 and grid[0, 6, 1, 1, 1] == 0
    assert grid[1, 6, 1, 1, 1] == 1 and grid[1, 6, 0, 0, 0] == 0
    torch.testing.assert_close(grid[1, :3, 1, 1, 1], torch.tensor([0.0, 1.0, 0.0]))


def test_voxelize_rejects_bad_shapes():
    with pytest.raises(ValueError, match="points must be"):
        voxelize(torch.zeros(4, 3), torch.zeros(4, 3), UNIT, 4)
    with pytest.raises(ValueError, match="colors must match"):
        voxelize(torch.zeros(1, 4, 3), torch.zeros(1, 5, 3), UNIT, 4)
    with pytest.raises(ValueError, match="bounds"):
        voxelize(torch.zeros(1, 4, 3), torch.zeros(1, 4, 3), (0, 0, 0, 1, 1), 4)
    with pytest.raises(ValueError, match="max must exceed"):
        voxelize(torch.zeros(1, 4, 3), torch.zeros(1, 4, 3), (0, 0, 0, 1, -1, 1), 4)


def test_position_voxel_round_trip_within_half_a_voxel():
    bounds = (-0.32, -0.32, -0.01, 0.32, 0.32, 0.63)
    v = 32
    g = torch.Generator().manual_seed(0)
    lo, hi = torch.tensor(bounds[:3]), torch.tensor(bounds[3:])
    xyz = lo + torch.rand(5000, 3, generator=g) * (hi - lo)
    idx = point_to_voxel_index(xyz, bounds, v)
    assert idx.dtype == torch.int64 and idx.min() >= 0 and idx.max() < v
    centre = voxel_index_to_point(idx, bounds, v)
    half = (hi - lo) / v / 2
    assert ((centre - xyz).abs() <= half + 1e-6).all()
    assert torch.equal(point_to_voxel_index(centre, bounds, v), idx)


def test_out_of_bounds_positions_clamp_and_are_detected():
    xyz = torch.tensor([[2.0, -1.0, 0.5], [0.5, 0.5, 0.5]])
    assert point_to_voxel_index(xyz, UNIT, 10).tolist() == [[9, 0, 5], [5, 5, 5]]
    assert points_in_bounds(xyz, UNIT).tolist() == [False, True]

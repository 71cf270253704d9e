import pytest
import torch
from model_helpers import BOUNDS, random_cloud
from tensordict import TensorDict

from imanip.models import (
    normalize_quaternion,
    point_to_voxel_index,
    points_in_bounds,
    quaternion_to_bins,
    quaternion_to_matrix,
)
from imanip.transforms import SE3Augmentation

V = 32


def _batch(b: int = 64, seed: int = 0, position=None):
    g = torch.Generator().manual_seed(seed)
    points, colors = random_cloud(b, 256, g)
    lo, hi = torch.tensor(BOUNDS[:3]), torch.tensor(BOUNDS[3:])
    if position is None:
        position = lo + (0.15 + 0.7 * torch.rand(b, 3, generator=g)) * (hi - lo)
    quaternion = normalize_quaternion(torch.randn(b, 4, generator=g))
    # Point 0 sits on the target; point 1 a few cm along the gripper's x axis.
    points[:, 0] = position
    points[:, 1] = position + 0.05 * quaternion_to_matrix(quaternion)[:, :, 0]
    return TensorDict(
        {
            "obs": {"points": points, "colors": colors},
            "action": {
                "position": position,
                "quaternion": quaternion,
                "trans_idx": point_to_voxel_index(position, BOUNDS, V),
                "rot_idx": quaternion_to_bins(quaternion),
            },
        },
        batch_size=[b],
    )


def test_targets_stay_in_the_grid_and_move_with_the_points():
    td = _batch()
    aug = SE3Augmentation(BOUNDS, V, generator=torch.Generator().manual_seed(1))
    out = aug(td)
    pos, quat = out["action", "position"], out["action", "quaternion"]
    assert points_in_bounds(pos, BOUNDS).all()
    idx = out["action", "trans_idx"]
    assert idx.min() >= 0 and idx.max() < V
    assert torch.equal(idx, point_to_voxel_index(pos, BOUNDS, V))
    assert torch.equal(out["action", "rot_idx"], quaternion_to_bins(quat))
    pts = out["obs", "points"]
    # The target point moved exactly as the target, and the orientation turned with the scene.
    torch.testing.assert_close(pts[:, 0], pos, atol=1e-5, rtol=0)
    torch.testing.assert_close(pts[:, 1] - pts[:, 0], 0.05 * quaternion_to_matrix(quat)[:, :, 0], atol=1e-5, rtol=0)
    # Rigid motion: distances between points are kept.
    d0 = torch.cdist(td["obs", "points"][:, :20], td["obs", "points"][:, :20])
    d1 = torch.cdist(pts[:, :20], pts[:, :20])
    torch.testing.assert_close(d0, d1, atol=1e-5, rtol=0)
    # Something did move, within the ranges: translation +-12.5 % plus yaw about the centre.
    moved = (pos - td["action", "position"]).norm(dim=-1)
    assert (moved > 1e-4).float().mean() > 0.9
    # The input batch is left alone.
    assert torch.equal(td["action", "position"], _batch()["action", "position"])


def test_yaw_is_a_multiple_of_five_degrees_within_45():
    td = _batch(b=200, seed=3)
    out = SE3Augmentation(BOUNDS, V, generator=torch.Generator().manual_seed(2))(td)
    before = td["obs", "points"][:, 1] - td["obs", "points"][:, 0]
    after = out["obs", "points"][:, 1] - out["obs", "points"][:, 0]
    yaw = torch.rad2deg(torch.atan2(after[:, 1], after[:, 0]) - torch.atan2(before[:, 1], before[:, 0]))
    yaw = (yaw + 180) % 360 - 180
    keep = before[:, :2].norm(dim=-1) > 0.01  # an x axis nearly vertical has no yaw to read
    assert (yaw[keep].abs() <= 45 + 1e-3).all()
    steps = yaw[keep] / 5
    assert (steps - steps.round()).abs().max() < 1e-2


def test_falls_back_to_identity_when_no_motion_fits():
    td = _batch(b=4)
    out = SE3Augmentation(BOUNDS, V, max_tries=0)(td)
    assert torch.equal(out["obs", "points"], td["obs", "points"])
    torch.testing.assert_close(out["action", "position"], td["action", "position"])
    assert torch.equal(out["action", "trans_idx"], td["action", "trans_idx"])


def test_a_target_in_a_corner_is_resampled_until_it_fits():
    corner = torch.tensor(BOUNDS[3:]) - 0.01
    td = _batch(b=32, position=corner.expand(32, 3).clone())
    out = SE3Augmentation(BOUNDS, V, max_tries=50, generator=torch.Generator().manual_seed(0))(td)
    assert points_in_bounds(out["action", "position"], BOUNDS).all()


def test_works_from_indices_alone_and_reports_missing_keys():
    td = _batch(b=8).exclude(("action", "position"), ("action", "quaternion"))
    out = SE3Augmentation(BOUNDS, V, generator=torch.Generator().manual_seed(0))(td)
    assert out["action", "trans_idx"].shape == (8, 3)
    with pytest.raises(ValueError, match="missing key"):
        SE3Augmentation(BOUNDS, V)(td.exclude(("action", "trans_idx")))


def test_the_hand_position_in_low_dim_moves_with_the_scene():
    td = _batch(b=16)
    hand = td["obs", "points"][:, 2].clone()
    low_dim = torch.cat([torch.rand(16, 3), hand, torch.rand(16, 1)], dim=-1)
    td.set(("obs", "low_dim"), low_dim)
    out = SE3Augmentation(BOUNDS, V, generator=torch.Generator().manual_seed(3), low_dim_position=(3, 6))(td)
    torch.testing.assert_close(out["obs", "low_dim"][:, 3:6], out["obs", "points"][:, 2], atol=1e-5, rtol=0)
    assert torch.equal(out["obs", "low_dim"][:, [0, 1, 2, 6]], low_dim[:, [0, 1, 2, 6]])
    assert not torch.allclose(out["obs", "low_dim"][:, 3:6], hand)
    untouched = SE3Augmentation(BOUNDS, V, generator=torch.Generator().manual_seed(3))(td)
    assert torch.equal(untouched["obs", "low_dim"], low_dim)
    with pytest.raises(ValueError, match="span 3"):
        SE3Augmentation(BOUNDS, V, low_dim_position=(3, 5))
    with pytest.raises(ValueError, match="needs 6"):
        SE3Augmentation(BOUNDS, V, low_dim_position=(3, 6))(td.set(("obs", "low_dim"), low_dim[:, :4]))

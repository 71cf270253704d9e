import math

import pytest
import torch
from model_helpers import make_batch

from imanip.models.voxelizer import flat_voxel_index
from imanip.objectives import KeyframeActionLoss
from imanip.objectives.soft_targets import circular_bin_target, voxel_target

from test_keyframe_loss import OracleActor


def test_voxel_target_peaks_on_the_label_and_falls_with_distance():
    idx = torch.tensor([[3, 7, 0], [15, 15, 15]])
    t = voxel_target(idx, 16, sigma=1.0)
    assert t.shape == (2, 16 ** 3)
    torch.testing.assert_close(t.sum(-1), torch.ones(2))
    assert torch.equal(t.argmax(-1), flat_voxel_index(idx, 16))
    grid = t[0].view(16, 16, 16)
    # one voxel away along any axis: exp(-1/2) of the peak; two: exp(-2)
    assert grid[4, 7, 0] / grid[3, 7, 0] == pytest.approx(math.exp(-0.5), rel=1e-5)
    assert grid[3, 5, 0] / grid[3, 7, 0] == pytest.approx(math.exp(-2.0), rel=1e-5)
    assert grid[3, 7, 1] == pytest.approx(grid[2, 7, 0].item(), rel=1e-5)
    # the grid's edge is not wrapped: the far side stays (almost) empty
    assert grid[15, 7, 0] < 1e-20


def test_sigma_zero_is_the_one_hot_target():
    idx = torch.tensor([[1, 2, 3]])
    t = voxel_target(idx, 8, sigma=0.0)
    assert t.sum() == 1 and t[0, flat_voxel_index(idx, 8)] == 1
    r = circular_bin_target(torch.tensor([5]), 72, 0.0)
    assert r.sum() == 1 and r[0, 5] == 1


def test_rotation_target_wraps_around_the_circle():
    t = circular_bin_target(torch.tensor([0, 71]), 72, sigma=1.0)
    torch.testing.assert_close(t.sum(-1), torch.ones(2))
    assert t[0, 71] == pytest.approx(t[0, 1].item()) and t[0, 71] > 0.1 * t[0, 0]
    assert t[1, 0] == pytest.approx(t[1, 70].item())
    assert t[0].argmax() == 0 and t[1].argmax() == 71


@pytest.mark.parametrize("bad", [-1.0, float("nan")])
def test_negative_or_nan_sigma_is_refused(bad):
    with pytest.raises(ValueError, match="sigma"):
        voxel_target(torch.zeros(1, 3, dtype=torch.long), 4, bad)
    with pytest.raises(ValueError, match="trans_sigma"):
        KeyframeActionLoss(OracleActor(16), trans_sigma=bad)
    with pytest.raises(ValueError, match="rot_sigma"):
        KeyframeActionLoss(OracleActor(16), rot_sigma=bad)


def test_soft_loss_prefers_a_near_miss_to_a_far_one():
    """With one-hot targets every wrong voxel costs the same; with a Gaussian the voxel
    next to the label costs less than one across the grid."""
    td = make_batch(batch=2)
    idx = td["action", "trans_idx"].long()
    v = 16

    def cost(shift, sigma):
        logits = torch.full((2, v, v, v), -20.0)
        moved = (idx + torch.tensor(shift)).clamp(0, v - 1)
        for i in range(2):
            logits[i, moved[i, 0], moved[i, 1], moved[i, 2]] = 20.0
        target = voxel_target(idx, v, sigma)
        return torch.nn.functional.cross_entropy(logits.view(2, -1), target).item()

    assert cost([1, 0, 0], 1.0) < cost([8, 8, 8], 1.0)
    assert cost([1, 0, 0], 0.0) == pytest.approx(cost([8, 8, 8], 0.0), rel=1e-4)


def test_loss_with_soft_targets_keeps_accuracy_and_gradients():
    td = make_batch(batch=4)
    hard = KeyframeActionLoss(OracleActor(16))(td.clone())
    soft = KeyframeActionLoss(OracleActor(16), trans_sigma=1.0, rot_sigma=1.0)(td.clone())
    for k in ("acc_trans", "acc_rot", "acc_grip", "acc_collision"):
        assert soft[k] == hard[k] == 1.0
    # a spike on the label pays for the mass the target spreads to its neighbours
    assert soft["loss_trans"] > hard["loss_trans"] + 1.0 and soft["loss_rot"] > hard["loss_rot"] + 1.0
    assert soft["loss_grip"] == hard["loss_grip"]
    # the soft target is what a trained head should match: its own logits give the floor
    target = voxel_target(td["action", "trans_idx"].long(), 16, 1.0)
    ce = torch.nn.functional.cross_entropy(target.clamp_min(1e-30).log(), target)
    assert ce < soft["loss_trans"]

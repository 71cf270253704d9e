"""Offline match, with a stand-in policy whose answers the test chooses."""

import types

import pytest
import torch

from imanip.evaluation.offline import action_match
from imanip.models.config import PolicyConfig
from imanip.models.voxelizer import point_to_voxel_index
from synthetic_data import synthetic_dataset


class _Points(torch.nn.Module):
    """Predicts, for sample i, the voxel of ``points[i]`` (and the demo's rotation and flags)."""

    def __init__(self, points, config):
        super().__init__()
        self.points, self.policy = points, types.SimpleNamespace(config=config)
        self.seen = 0

    def forward(self, td):
        cfg, b = self.policy.config, td.batch_size[0]
        v = cfg.voxel_size
        idx = point_to_voxel_index(self.points[self.seen : self.seen + b], cfg.scene_bounds, v)
        self.seen += b
        trans = torch.zeros(b, v, v, v)
        trans[torch.arange(b), idx[:, 0], idx[:, 1], idx[:, 2]] = 1.0
        rot = torch.nn.functional.one_hot(td["action", "rot_idx"], cfg.rotation_bins).float()
        grip = torch.nn.functional.one_hot(td["action", "grip"].reshape(-1), 2).float()
        coll = torch.nn.functional.one_hot(td["action", "collision"].reshape(-1), 2).float()
        td.set(("q", "trans"), trans).set(("q", "rot"), rot).set(("q", "grip"), grip).set(("q", "collision"), coll)
        return td


def test_stays_counts_predictions_of_the_pose_the_tool_stands_at():
    ds = synthetic_dataset(n=8)
    target = ds.data["action", "position"]
    tool = target.clone()
    tool[:, 0] += torch.tensor([0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0.0, 0.0])  # the last two stand at their target
    ds.data["obs", "low_dim"][:, 3:6] = tool
    config = PolicyConfig.cpu(scene_bounds=tuple(ds.meta["bounds"]))
    # Samples 0-1 are sent where the tool stands, 2-5 to their target; 6-7 to their target,
    # which is where the tool stands too: they do not count (their target is not elsewhere).
    answers = torch.cat([tool[:2], target[2:]])
    out = action_match(_Points(answers, config), ds, batch=3)
    assert out["stays"] == pytest.approx(2 / 6) and out["away"] == 6
    assert out["trans"] == pytest.approx(6 / 8)
    assert out["all"] == pytest.approx(6 / 8)

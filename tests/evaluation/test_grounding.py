"""The instruction-swap test, with stand-in policies that do or do not read the instruction."""

import types

import pytest
import torch

from imanip.evaluation.grounding import instruction_sensitivity, swapped_instructions
from imanip.models.config import PolicyConfig
from imanip.models.voxelizer import point_to_voxel_index
from synthetic_data import synthetic_dataset

LEFT, RIGHT = torch.tensor([0.0, 0.2, 0.1]), torch.tensor([0.0, -0.2, 0.1])


class _Chooser(torch.nn.Module):
    """Sends the tool to LEFT or RIGHT: by the instruction's side, or always LEFT."""

    def __init__(self, config, reads: bool):
        super().__init__()
        self.policy, self.reads = types.SimpleNamespace(config=config), reads

    def forward(self, td):
        cfg, b = self.policy.config, td.batch_size[0]
        v = cfg.voxel_size
        texts = list(td["instruction"])
        points = torch.stack([RIGHT if self.reads and "right" in t else LEFT for t in texts])
        idx = point_to_voxel_index(points, cfg.scene_bounds, v)
        trans = torch.zeros(b, v, v, v)
        trans[torch.arange(b), idx[:, 0], idx[:, 1], idx[:, 2]] = 1.0
        flat = torch.zeros(b, 3, cfg.rotation_bins)
        td.set(("q", "trans"), trans).set(("q", "rot"), flat).set(("q", "grip"), torch.zeros(b, 2))
        td.set(("q", "collision"), torch.zeros(b, 2))
        return td


def _two_sided(n=8):
    ds = synthetic_dataset(n=n)
    ds.data["episode"] = torch.arange(n) % 2  # episode 0 says left, episode 1 right
    ds.data["keyframe_idx"] = torch.arange(n) // 2 % 2  # samples 0-1 and 4-5 are first keyframes
    ds.data["action", "position"] = torch.stack([LEFT if e == 0 else RIGHT for e in ds.data["episode"]])
    ds.meta["instructions"] = ["turn left tap", "turn right tap"]
    config = PolicyConfig.cpu(scene_bounds=tuple(ds.meta["bounds"]))
    ds.data["action", "trans_idx"] = point_to_voxel_index(ds.data["action", "position"], config.scene_bounds,
                                                          config.voxel_size).long()
    return ds, config


def test_a_policy_that_reads_the_instruction_moves_and_picks_the_named_object():
    ds, config = _two_sided()
    out = instruction_sensitivity(_Chooser(config, reads=True), ds, batch=3)
    assert out["moved"] == 1.0 and out["samples"] == 8
    assert out["first_keyframe"] == 1.0 and out["first_keyframes"] == 4


def test_a_policy_that_ignores_it_does_not_move_and_guesses():
    ds, config = _two_sided()
    out = instruction_sensitivity(_Chooser(config, reads=False), ds, batch=3)
    assert out["moved"] == 0.0
    assert out["first_keyframe"] == 0.5  # right for the left episodes only


def test_one_instruction_has_nothing_to_swap():
    ds = synthetic_dataset(n=4)
    config = PolicyConfig.cpu(scene_bounds=tuple(ds.meta["bounds"]))
    assert instruction_sensitivity(_Chooser(config, reads=True), ds)["moved"] is None
    with pytest.raises(ValueError, match="two distinct instructions"):
        swapped_instructions(["a"], ["a", "a"])
    assert swapped_instructions(["b", "a"], ["a", "b", "a"]) == ["a", "b"]

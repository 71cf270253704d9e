import math

import pytest
import torch
from model_helpers import make_batch, tiny_config
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.objectives import LossModule

from imanip.models import VoxelPolicy, VoxelPolicyModule
from imanip.objectives import KeyframeActionLoss

LOSSES = ["loss_trans", "loss_rot", "loss_grip", "loss_collision"]


class OracleActor(TensorDictModuleBase):
    """Writes logits that put all their mass on the targets (or, shifted, elsewhere)."""

    in_keys = [("action", "trans_idx")]
    out_keys = [("q", "trans"), ("q", "rot"), ("q", "grip"), ("q", "collision")]

    def __init__(self, v: int, wrong: bool = False):
        super().__init__()
        self.v, self.wrong = v, wrong

    def forward(self, td):
        b, v, s = td.batch_size[0], self.v, int(self.wrong)
        trans = torch.zeros(b, v, v, v)
        rot = torch.zeros(b, 3, 72)
        grip, coll = torch.zeros(b, 2), torch.zeros(b, 2)
        for i in range(b):
            x, y, z = ((td["action", "trans_idx"][i] + s) % v).tolist()
            trans[i, x, y, z] = 100.0
            for a in range(3):
                rot[i, a, (int(td["action", "rot_idx"][i, a]) + s) % 72] = 100.0
            grip[i, (int(td["action", "grip"][i]) + s) % 2] = 100.0
            coll[i, (int(td["action", "collision"][i]) + s) % 2] = 100.0
        td.set(("q", "trans"), trans)
        td.set(("q", "rot"), rot)
        td.set(("q", "grip"), grip)
        td.set(("q", "collision"), coll)
        return td


def test_is_a_torchrl_loss_module_with_expected_outputs():
    cfg = tiny_config()
    loss = KeyframeActionLoss(VoxelPolicyModule(VoxelPolicy(cfg)))
    assert isinstance(loss, LossModule)
    td = make_batch(batch=3)
    out = loss(td)
    assert set(LOSSES) <= set(out.keys())
    for k in LOSSES:
        assert out[k].shape == () and torch.isfinite(out[k]) and out[k] > 0
    # Untrained: about uniform, so trans ~ log(V^3) and rot ~ 3 log(72).
    assert abs(out["loss_trans"].item() - math.log(16**3)) < 2.0
    assert abs(out["loss_rot"].item() - 3 * math.log(72)) < 3.0
    total = sum(out[k] for k in LOSSES)
    total.backward()
    assert ("q", "trans") in td.keys(include_nested=True), "later losses read the logits from the batch"
    assert ("action", "trans_idx") in loss.in_keys and ("obs", "points") in loss.in_keys


def test_oracle_logits_give_zero_loss_and_full_accuracy():
    td = make_batch(batch=4)
    out = KeyframeActionLoss(OracleActor(16))(td)
    for k in LOSSES:
        assert out[k].item() < 1e-6
    for k in ["acc_trans", "acc_rot", "acc_rot_axis", "acc_grip", "acc_collision"]:
        assert out[k].item() == 1.0
    wrong = KeyframeActionLoss(OracleActor(16, wrong=True))(td)
    assert wrong["acc_trans"] == 0 and wrong["acc_rot"] == 0 and wrong["loss_trans"] > 50


def test_weights_and_per_sample_reduction():
    td = make_batch(batch=4)
    out = KeyframeActionLoss(OracleActor(16, wrong=True), rot_weight=0.5, reduction="none")(td)
    assert out.batch_size == (4,) and out["loss_trans"].shape == (4,)
    ref = KeyframeActionLoss(OracleActor(16, wrong=True), reduction="none")(td)
    torch.testing.assert_close(out["loss_rot"], 0.5 * ref["loss_rot"])


def test_missing_or_malformed_targets_raise():
    loss = KeyframeActionLoss(OracleActor(16))
    td = make_batch(batch=2)
    with pytest.raises(ValueError, match=r"missing target key \('action', 'grip'\)"):
        KeyframeActionLoss(VoxelPolicyModule(VoxelPolicy(tiny_config())))(td.exclude(("action", "grip")))
    bad = td.clone()
    bad["action", "rot_idx"] = torch.full((2, 3), 72)
    with pytest.raises(ValueError, match="outside"):
        KeyframeActionLoss(_Passthrough(td))(bad)
    bad = td.clone()
    bad["action"] = TensorDict({**td["action"].to_dict(), "trans_idx": torch.zeros(2, 2, dtype=torch.long)}, [2])
    with pytest.raises(ValueError, match=r"must be \(2, 3\)"):
        KeyframeActionLoss(_Passthrough(td))(bad)
    assert loss(td)["acc_trans"] == 1.0


class _Passthrough(TensorDictModuleBase):
    """Writes fixed logits of the right shapes, whatever the targets."""

    in_keys = []
    out_keys = [("q", "trans"), ("q", "rot"), ("q", "grip"), ("q", "collision")]

    def __init__(self, td):
        super().__init__()
        self.b = td.batch_size[0]

    def forward(self, td):
        td.set(("q", "trans"), torch.zeros(self.b, 16, 16, 16))
        td.set(("q", "rot"), torch.zeros(self.b, 3, 72))
        td.set(("q", "grip"), torch.zeros(self.b, 2))
        td.set(("q", "collision"), torch.zeros(self.b, 2))
        return td


def test_offset_loss_is_zero_at_the_true_offset_and_trains_the_head():
    from imanip.models.voxelizer import voxel_offset

    cfg = tiny_config()
    module = VoxelPolicyModule(VoxelPolicy(cfg))
    td = make_batch(batch=4)
    out = KeyframeActionLoss(module)(td.clone())
    assert out["loss_offset"] > 0
    out["loss_offset"].backward()
    assert module.policy.decoder.offset_head.weight.grad.abs().sum() > 0

    class OffsetOracle(OracleActor):
        def forward(self, td):
            td = super().forward(td)
            b, v = td.batch_size[0], self.v
            off = torch.zeros(b, 3, v, v, v)
            truth = voxel_offset(td["action", "position"], td["action", "trans_idx"], cfg.scene_bounds, v)
            for i in range(b):
                x, y, z = td["action", "trans_idx"][i].tolist()
                off[i, :, x, y, z] = truth[i]
            td.set(("q", "offset"), off)
            return td

    exact = KeyframeActionLoss(OffsetOracle(cfg.voxel_size), bounds=cfg.scene_bounds)(td.clone())
    assert exact["loss_offset"].item() < 1e-6
    assert KeyframeActionLoss(OracleActor(16))(td.clone())["loss_offset"].item() == 0.0
    with pytest.raises(ValueError, match="position"):
        KeyframeActionLoss(module)(td.exclude(("action", "position")))


def test_renaming_the_loss_target_moves_the_policys_teacher_forcing_with_it():
    from imanip.models import VoxelPolicy, VoxelPolicyModule
    from model_helpers import tiny_config

    module = VoxelPolicyModule(VoxelPolicy(tiny_config()))
    loss = KeyframeActionLoss(module)
    assert module.teacher_key == ("action", "trans_idx")
    loss.set_keys(trans_idx=("target", "voxel"))
    assert module.teacher_key == ("target", "voxel") and ("target", "voxel") in loss.in_keys

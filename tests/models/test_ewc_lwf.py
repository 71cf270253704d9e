"""The regularisers of the EWC and LwF baselines, on their own."""

import pytest
import torch
from model_helpers import make_batch, tiny_config
from tensordict import TensorDict

from imanip.continual.plugins import make_teacher
from imanip.models import VoxelPolicy, VoxelPolicyModule
from imanip.objectives import KeyframeActionLoss
from imanip.objectives.ewc import EWCPenalty, estimate_fisher
from imanip.objectives.lwf import LwFLoss
from imanip.objectives.distillation import DistillationLoss


def _module(seed=0):
    torch.manual_seed(seed)
    return VoxelPolicyModule(VoxelPolicy(tiny_config())).eval()


def test_lwf_is_zero_against_an_identical_teacher_and_pulls_a_moved_student_back():
    module = _module()
    teacher = make_teacher(module)
    loss_fn, lwf = KeyframeActionLoss(module), LwFLoss(teacher, weight=1.0)
    batch = make_batch(batch=2, n=256, voxel_size=16)
    with pytest.raises(ValueError, match="action loss"):
        lwf(batch.clone())
    td = batch.clone()
    loss_fn(td)
    assert lwf(td)["loss_lwf"].item() == pytest.approx(0.0, abs=1e-5)
    with torch.no_grad():
        for p in module.policy.decoder.parameters():
            p.add_(0.3 * torch.randn_like(p))
    td = batch.clone()
    loss_fn(td)
    moved = lwf(td)["loss_lwf"]
    assert moved.item() > 1e-3
    moved.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.policy.decoder.parameters())
    assert all(p.grad is None for p in teacher.parameters()), "the teacher must stay frozen"


def test_ewc_penalty_is_zero_at_the_anchor_and_weighs_each_move_by_its_fisher():
    module = _module()
    named = dict(module.named_parameters())
    name, param = next(iter(named.items()))
    ewc = EWCPenalty(module, weight=2.0)
    fisher = {n: torch.zeros_like(p) for n, p in named.items()}
    fisher[name] = torch.full_like(param, 3.0)
    ewc.consolidate(fisher)
    empty = TensorDict({}, [])
    assert ewc(empty)["loss_ewc"].item() == 0.0
    with torch.no_grad():
        param.add_(0.5)
        other = next(p for n, p in named.items() if n != name)
        other.add_(10.0)  # a zero-Fisher parameter moves freely
    expected = 0.5 * 2.0 * 3.0 * 0.25 * param.numel()
    assert ewc(empty)["loss_ewc"].item() == pytest.approx(expected, rel=1e-5)
    ewc.consolidate(fisher)  # a second stage adds its Fisher and re-anchors
    assert ewc(empty)["loss_ewc"].item() == 0.0 and torch.equal(ewc.fisher[name], torch.full_like(param, 6.0))


def test_estimated_fisher_is_a_mean_of_squared_gradients():
    module = _module()
    batch = make_batch(batch=2, n=256, voxel_size=16)
    fisher = estimate_fisher(module, KeyframeActionLoss(module), lambda: batch.clone(), batches=2)
    assert set(fisher) == {n for n, _ in module.named_parameters()}
    assert all((f >= 0).all() for f in fisher.values())
    assert sum(float(f.sum()) for f in fisher.values()) > 0


def test_teacher_losses_work_before_or_after_the_action_loss():
    torch.manual_seed(0)
    module = VoxelPolicyModule(VoxelPolicy(tiny_config())).eval()
    teacher = make_teacher(module)
    with torch.no_grad():
        for p in module.policy.decoder.parameters():
            p.add_(0.1 * torch.randn_like(p))
    batch = make_batch(batch=2, n=256, voxel_size=16)
    for make in (lambda: DistillationLoss(teacher, 1.0, student=module), lambda: LwFLoss(teacher, 1.0, student=module)):
        first = batch.clone()
        early = make()(first)
        KeyframeActionLoss(module)(first)
        second = batch.clone()
        KeyframeActionLoss(module)(second)
        late = make()(second)
        (key,) = early.keys()
        assert early[key].item() > 0 and torch.allclose(early[key], late[key])
    renamed = DistillationLoss(teacher, 1.0, student=module)
    renamed.set_keys(trans_idx=("target", "voxel"))
    td = batch.clone()
    td.set(("target", "voxel"), td.get(("action", "trans_idx")))
    del td["action", "trans_idx"]
    assert renamed(td)["loss_distill"].item() > 0, "the declared key is the one read"

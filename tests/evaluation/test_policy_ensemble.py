"""Policy ensembles: the mixture of the members' distributions, without a simulator."""

import math

import pytest
import torch

from imanip.evaluation.candidates import candidate_actions
from imanip.evaluation.rollout import policy_action
from imanip.files import DataFileError
from imanip.models import VoxelPolicy, VoxelPolicyModule
from imanip.evaluation.ensemble import PolicyEnsemble, mixture_logits
from imanip.models.factory import build_policy, policy_state
from imanip.models.policy import HEAD_TARGET_KEY
from imanip.models.voxelizer import argmax_voxel

from model_helpers import make_batch, tiny_config
from test_fallback_decoding import _observation

HEADS = ("trans", "rot", "grip", "collision", "offset")


def _member(seed: int, **overrides) -> VoxelPolicyModule:
    torch.manual_seed(seed)
    return VoxelPolicyModule(VoxelPolicy(tiny_config(**overrides))).eval()


def _batch(**kw):
    td = make_batch(batch=3, **kw)
    del td["action"]
    return td


def test_mixture_logits_are_the_log_of_the_mean_probability():
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(2, 4, 5, generator=g), torch.randn(2, 4, 5, generator=g)
    got = mixture_logits([a, b], dims=2)
    want = ((a.reshape(2, -1).softmax(-1) + b.reshape(2, -1).softmax(-1)) / 2).log().reshape(2, 4, 5)
    assert torch.allclose(got, want, atol=1e-6)
    # over the last dimension only: each row is a distribution of its own
    row = mixture_logits([a, b], dims=1)
    assert torch.allclose(row.exp().sum(-1), torch.ones(2, 4), atol=1e-6)


def test_two_copies_of_one_policy_act_as_that_policy():
    member = _member(0)
    twin = build_policy(policy_state(member)).eval()
    ens = PolicyEnsemble([member, twin]).eval()
    with torch.no_grad():
        alone = member(_batch())
        both = ens(_batch())
    for head in ("trans", "rot", "grip", "collision"):
        assert torch.allclose(both["q", head].softmax(-1), alone["q", head].float().softmax(-1), atol=1e-5), head
    assert torch.allclose(both["q", "offset"], alone["q", "offset"].float(), atol=1e-6)
    assert torch.equal(argmax_voxel(both["q", "trans"]), argmax_voxel(alone["q", "trans"]))


@pytest.mark.parametrize("local_features", [True, False])
def test_the_heads_are_mixed_at_the_mixture_argmax(local_features):
    members = [_member(s, local_features=local_features) for s in (1, 2, 3)]
    ens = PolicyEnsemble(members).eval()
    with torch.no_grad():
        got = ens(_batch())
        first = [m(_batch()) for m in members]
        trans = mixture_logits([o["q", "trans"] for o in first], dims=3)
        chosen = argmax_voxel(trans)
        if local_features:
            # every member's rotation, gripper and collision heads read at the voxel the
            # ensemble picked, not at their own argmax
            reread = [m(_batch().set(HEAD_TARGET_KEY, chosen)) for m in members]
        else:
            reread = first
    assert torch.allclose(got["q", "trans"], trans, atol=1e-6)
    for head in ("rot", "grip", "collision"):
        want = mixture_logits([o["q", head] for o in reread], dims=1)
        assert torch.allclose(got["q", head], want, atol=1e-5), head
    want_offset = torch.stack([o["q", "offset"].float() for o in first]).mean(0)
    assert torch.allclose(got["q", "offset"], want_offset, atol=1e-6)
    assert set(got["q"].keys()) == set(HEADS)


def test_a_given_head_target_is_honoured():
    members = [_member(s) for s in (4, 5)]
    ens = PolicyEnsemble(members).eval()
    target = torch.tensor([[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    with torch.no_grad():
        got = ens(_batch().set(HEAD_TARGET_KEY, target))
        want = mixture_logits([m(_batch().set(HEAD_TARGET_KEY, target))["q", "rot"] for m in members], dims=1)
    assert torch.allclose(got["q", "rot"], want, atol=1e-5)


def test_an_ensemble_drives_the_rollout_helpers():
    """The greedy keyframe and the fallback candidates of one environment observation."""
    members = [_member(s) for s in (6, 7)]
    ens = PolicyEnsemble(members).eval()
    obs = _observation(ens.policy.config)
    action = policy_action(ens, obs)
    assert action.shape == (9,) and bool(torch.isfinite(action).all())
    ranked = candidate_actions(ens, obs, 3)
    assert torch.allclose(ranked[0], action, atol=1e-6)
    assert ranked.shape[0] == 3


def test_state_round_trip_rebuilds_the_same_ensemble():
    ens = PolicyEnsemble([_member(8), _member(9)]).eval()
    state = policy_state(ens)
    assert sorted(state) == ["ensemble"] and len(state["ensemble"]) == 2
    again = build_policy(state)
    assert isinstance(again, PolicyEnsemble) and not again.training
    with torch.no_grad():
        a, b = ens(_batch()), again(_batch())
    for head in HEADS:
        assert torch.equal(a["q", head], b["q", head]), head


def test_members_must_mean_the_same_actions():
    with pytest.raises(ValueError, match="at least two"):
        PolicyEnsemble([_member(0)])
    with pytest.raises(ValueError, match="voxel_size"):
        PolicyEnsemble([_member(0), _member(1, voxel_size=8)])
    bounds = (-0.3, -0.3, 0.0, 0.3, 0.3, 0.6)
    with pytest.raises(ValueError, match="scene_bounds"):
        PolicyEnsemble([_member(0), _member(1, scene_bounds=bounds)])
    with pytest.raises(ValueError, match="not a VoxelPolicyModule"):
        PolicyEnsemble([_member(0), torch.nn.Linear(2, 2)])
    with pytest.raises(ValueError, match="b.pt has local_features=False, a.pt has True"):
        PolicyEnsemble([_member(0, local_features=True), _member(1, local_features=False)], names=["a.pt", "b.pt"])
    with pytest.raises(DataFileError, match="f.pt.*at least two"):
        build_policy({"ensemble": [policy_state(_member(0))]}, "f.pt")
    with pytest.raises(DataFileError, match=r"f.pt \(member 1\)"):
        build_policy({"ensemble": [policy_state(_member(0)), {"config": {}}]}, "f.pt")


def test_an_ensemble_is_not_trained():
    ens = PolicyEnsemble([_member(0), _member(1)])
    assert not ens.training
    with pytest.raises(RuntimeError, match="train its members"):
        ens.train()
    assert math.isclose(float(mixture_logits([torch.zeros(1, 2)] * 3, 1).exp().sum()), 1.0, rel_tol=1e-6)



def test_an_ensemble_reaches_the_worker_processes_whole():
    """Workers rebuild the policy from its state (``_init_worker``): an ensemble must come
    back as one, every member with its own weights."""
    from imanip.evaluation import rollout

    module = PolicyEnsemble([_member(0), _member(1)])
    threads = torch.get_num_threads()
    try:
        rollout._init_worker(policy_state(module), 2)
        rebuilt = rollout._WORKER["module"]
    finally:
        rollout._WORKER.clear()
        torch.set_num_threads(threads)
    assert isinstance(rebuilt, PolicyEnsemble) and len(rebuilt.members) == 2 and not rebuilt.training
    with torch.no_grad():
        a, b = module(_batch()), rebuilt(_batch())
    for head in HEADS:
        assert torch.equal(a["q", head], b["q", head]), head


def test_wrappers_are_not_saved_as_one_policy_and_have_their_own_digest(tmp_path):
    from imanip.models.digest import policy_digest
    from imanip.evaluation.guidance import InstructionGuidance
    from imanip.training.checkpoint import save_policy

    a, b = _member(0), _member(1)
    ens = PolicyEnsemble([a, b])
    with pytest.raises(ValueError, match="save each policy"):
        save_policy(ens, tmp_path / "ens.pt")
    assert not (tmp_path / "ens.pt").exists()
    guided = InstructionGuidance(a, {"toy": ["pick up the cube", "stack blocks"]})
    digests = {policy_digest(m) for m in (a, b, ens, PolicyEnsemble([b, a]), guided,
                                          InstructionGuidance(a, {"toy": ["pick up the cube"]}))}
    assert len(digests) == 6
    assert policy_digest(PolicyEnsemble([_member(0), _member(1)])) == policy_digest(ens)

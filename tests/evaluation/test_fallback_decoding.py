"""Fallback decoding's ranking, without a simulator."""

import pytest
import torch
from tensordict import TensorDict

from imanip.evaluation.candidates import candidate_actions, ranked_voxels
from imanip.evaluation.rollout import policy_action
from imanip.models import VoxelPolicy, VoxelPolicyModule
from imanip.models.actions import decode_action
from imanip.models.policy import HEAD_TARGET_KEY
from imanip.models.voxelizer import point_to_voxel_index

from model_helpers import make_batch, tiny_config
from synthetic_data import synthetic_dataset


def test_ranked_voxels_are_best_first_and_apart():
    heat = torch.zeros(8, 8, 8)
    heat[2, 2, 2] = 5.0
    heat[2, 2, 3] = 4.0  # the best one's neighbour: suppressed
    heat[6, 1, 1] = 3.0
    heat[2, 4, 2] = 2.0  # two voxels away: kept with separation 1
    got = ranked_voxels(heat, 3, separation=1)
    assert got.tolist() == [[2, 2, 2], [6, 1, 1], [2, 4, 2]]
    assert ranked_voxels(heat, 2, separation=0).tolist() == [[2, 2, 2], [2, 2, 3]]
    # a grid suppressed whole gives fewer than k
    assert ranked_voxels(torch.zeros(2, 2, 2), 5, separation=1).shape == (1, 3)


def test_ranked_voxels_name_bad_input():
    with pytest.raises(ValueError, match=r"\(V, V, V\)"):
        ranked_voxels(torch.zeros(4, 4), 2)
    with pytest.raises(ValueError, match="k >= 1"):
        ranked_voxels(torch.zeros(4, 4, 4), 0)


def test_decode_action_reads_the_voxels_it_is_given():
    v = 8
    td = TensorDict({"q": {"trans": torch.zeros(2, v, v, v), "rot": torch.zeros(2, 3, 72),
                           "grip": torch.zeros(2, 2), "collision": torch.zeros(2, 2)}}, [2])
    bounds = (0.0, 0.0, 0.0, 0.8, 0.8, 0.8)
    idx = torch.tensor([[1, 2, 3], [7, 0, 5]])
    out = decode_action(td, bounds, trans_idx=idx)
    assert out["trans_idx"].tolist() == idx.tolist()
    assert torch.allclose(out["position"], (idx.float() + 0.5) * 0.1)
    with pytest.raises(ValueError, match=r"trans_idx must be \(2, 3\)"):
        decode_action(td, bounds, trans_idx=idx[:1])


def _observation(cfg):
    sample = synthetic_dataset(1).data[0]
    obs = sample.get("obs").clone()
    obs.set("low_dim", torch.linspace(-1, 1, cfg.proprio_dim))
    obs.set_non_tensor("instruction", "do the toy task")
    return obs


@pytest.mark.parametrize("local_features", [True, False])
def test_the_first_candidate_is_the_greedy_keyframe_and_the_rest_are_other_places(local_features):
    torch.manual_seed(0)
    cfg = tiny_config(local_features=local_features)
    module = VoxelPolicyModule(VoxelPolicy(cfg)).eval()
    obs = _observation(cfg)
    greedy = policy_action(module, obs)
    cands = candidate_actions(module, obs, 4, separation=1)
    assert cands.shape == (4, 9)
    assert torch.allclose(cands[0], greedy, atol=1e-6)
    idx = point_to_voxel_index(cands[:, :3], cfg.scene_bounds, cfg.voxel_size)
    for a in range(4):
        for b in range(a + 1, 4):
            assert int((idx[a] - idx[b]).abs().max()) > 1, (idx[a], idx[b])


def test_the_heads_read_the_named_voxel_in_evaluation():
    torch.manual_seed(0)
    cfg = tiny_config(local_features=True)
    module = VoxelPolicyModule(VoxelPolicy(cfg)).eval()
    batch = make_batch(2, proprio_dim=cfg.proprio_dim)
    with torch.no_grad():
        free = module(batch.clone())
        argmax = decode_action(free, cfg.scene_bounds)["trans_idx"]
        at_argmax = module(batch.clone().set(HEAD_TARGET_KEY, argmax))
        elsewhere = module(batch.clone().set(HEAD_TARGET_KEY, (argmax + 7) % cfg.voxel_size))
    # naming the argmax changes nothing; naming another voxel changes what the heads see
    assert torch.allclose(at_argmax["q", "rot"], free["q", "rot"])
    assert not torch.allclose(elsewhere["q", "rot"], free["q", "rot"])
    assert torch.equal(elsewhere["q", "trans"], free["q", "trans"])

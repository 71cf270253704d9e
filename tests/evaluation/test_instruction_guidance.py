"""Instruction guidance of the translation heatmap, without a simulator."""

import math
from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from imanip.data.batches import instruction_list
from imanip.files import DataFileError
from imanip.models import VoxelPolicy, VoxelPolicyModule
from imanip.evaluation.ensemble import PolicyEnsemble
from imanip.models.factory import build_policy, policy_state
from imanip.evaluation.guidance import InstructionGuidance, instruction_sets, skill_instructions
from imanip.models.policy import HEAD_TARGET_KEY
from imanip.models.voxelizer import argmax_voxel

from model_helpers import make_batch, tiny_config

V = 4


class Scripted(TensorDictModuleBase):
    """A stand-in policy: each instruction's heatmap is given; the rotation logits say at
    which voxel the heads were read (its flat index), so a test sees the re-read."""

    def __init__(self, heatmaps: dict, local_features: bool = True):
        super().__init__()
        self.heatmaps = heatmaps
        self.policy = SimpleNamespace(config=SimpleNamespace(local_features=local_features))
        self.q_keys = {k: ("q", k) for k in ("trans", "rot", "grip", "collision")}
        self.features_key = "features"
        self.in_keys, self.out_keys = ["instruction"], [*self.q_keys.values(), "features"]
        self.calls = []

    def forward(self, td):
        texts = instruction_list(td)
        trans = torch.stack([self.heatmaps[t] for t in texts])
        at = td.get(HEAD_TARGET_KEY) if HEAD_TARGET_KEY in td.keys(True) else argmax_voxel(trans)
        self.calls.append((texts, at.tolist()))
        flat = at[:, 0] * V * V + at[:, 1] * V + at[:, 2]
        td.set(("q", "trans"), trans)
        td.set(("q", "rot"), flat.float().reshape(-1, 1, 1).expand(-1, 3, 72).clone())
        td.set(("q", "grip"), torch.zeros(len(texts), 2))
        td.set(("q", "collision"), torch.zeros(len(texts), 2))
        td.set("features", torch.zeros(len(texts), 5))
        return td


def _heat(values: dict) -> torch.Tensor:
    """A (V, V, V) heatmap of logits: -5 everywhere but at the given flat voxels."""
    h = torch.full((V ** 3,), -5.0)
    for flat, logit in values.items():
        h[flat] = logit
    return h.reshape(V, V, V)


def _input(text: str) -> TensorDict:
    td = TensorDict({"obs": {"low_dim": torch.zeros(1, 2)}}, [1])
    td.set_non_tensor("instruction", text)
    return td


def test_instruction_sets_hold_each_skill_whole():
    sets = instruction_sets({"tap": ["left", "right", "left"], "jar": ["red"]})
    assert sets == {"left": ["left", "right"], "right": ["left", "right"], "red": ["red"]}


def test_the_voxel_the_instruction_favours_wins_a_close_call():
    # Under "left" the policy barely prefers the right tap (voxel 2 over voxel 1); under
    # "right" it prefers it much more: what "left" adds points at voxel 1.
    heat = {"left": _heat({1: 2.0, 2: 2.2}), "right": _heat({1: 0.0, 2: 3.0})}
    policy = Scripted(heat)
    guided = InstructionGuidance(policy, {"tap": ["left", "right"]}, weight=1.0, plausibility=0.1)
    with torch.no_grad():
        out = guided(_input("left"))
    assert int(out["q", "trans"].reshape(-1).argmax()) == 1
    cond = heat["left"].reshape(-1).log_softmax(-1)
    other = heat["right"].reshape(-1).log_softmax(-1)
    marginal = torch.logaddexp(cond, other) - math.log(2)
    want = cond + (cond - marginal)
    keep = cond >= cond.max() + math.log(0.1)
    got = out["q", "trans"].reshape(-1)
    assert torch.allclose(got[keep], want[keep], atol=1e-5)
    assert bool(torch.isinf(got[~keep]).all()), "implausible voxels are out"
    # the heads were read again at the guided voxel
    assert out["q", "rot"][0, 0, 0].item() == 1.0
    assert policy.calls[-1] == (["left"], [[0, 0, 1]])
    # without local features the heads come from the batched pass
    flat = InstructionGuidance(Scripted(heat, local_features=False), {"tap": ["left", "right"]})
    assert flat(_input("left"))["q", "rot"][0, 0, 0].item() == 2.0


def test_agreeing_instructions_and_weight_zero_leave_the_argmax():
    same = _heat({5: 1.0, 9: 0.8})
    policy = Scripted({"red": same, "blue": same.clone(), "solo": _heat({3: 1.0})})
    guided = InstructionGuidance(policy, {"jar": ["red", "blue"], "one": ["solo"]}, weight=3.0)
    assert int(guided(_input("red"))["q", "trans"].reshape(-1).argmax()) == 5
    # one instruction, or one the table does not know: decoded as the policy does
    assert torch.equal(guided(_input("solo"))["q", "trans"][0], policy.heatmaps["solo"])
    policy.heatmaps["unknown"] = _heat({7: 1.0})
    assert torch.equal(guided(_input("unknown"))["q", "trans"][0], policy.heatmaps["unknown"])
    heat = {"left": _heat({1: 2.0, 2: 2.2}), "right": _heat({1: 0.0, 2: 3.0})}
    off = InstructionGuidance(Scripted(heat), {"tap": ["left", "right"]}, weight=0.0)
    assert int(off(_input("left"))["q", "trans"].reshape(-1).argmax()) == 2


def test_a_real_policy_and_an_ensemble_are_guided_batch_by_batch():
    torch.manual_seed(0)
    members = [VoxelPolicyModule(VoxelPolicy(tiny_config())).eval() for _ in range(2)]
    table = {"toy": ["pick up the cube", "stack blocks"], "drawer": ["open the top drawer", "push the red button"]}
    for module in (members[0], PolicyEnsemble(members)):
        guided = InstructionGuidance(module, table, weight=1.0)
        td = make_batch(batch=3)
        del td["action"]
        with torch.no_grad():
            out = guided(td.clone())
            rows = [guided(td[i: i + 1].clone()) for i in range(3)]
        for head in ("trans", "rot", "grip", "collision", "offset"):
            assert out["q", head].shape[0] == 3
            for i in range(3):
                assert torch.allclose(out["q", head][i], rows[i]["q", head][0], atol=1e-5), head
        again = build_policy(policy_state(guided))
        assert isinstance(again, InstructionGuidance) and again.weight == 1.0
        with torch.no_grad():
            assert torch.equal(again(td.clone())["q", "trans"], out["q", "trans"])


def test_skill_instructions_come_from_the_suite():
    table = skill_instructions(["turn_tap"])
    assert len(table["turn_tap"]) == 2 and len(set(table["turn_tap"])) == 2


def test_bad_settings_are_named():
    policy = Scripted({"a": _heat({})})
    with pytest.raises(ValueError, match="weight"):
        InstructionGuidance(policy, {}, weight=-1.0)
    with pytest.raises(ValueError, match="plausibility"):
        InstructionGuidance(policy, {}, plausibility=0.0)
    guided = InstructionGuidance(policy, {})
    with pytest.raises(ValueError, match="guided already"):
        InstructionGuidance(guided, {})
    with pytest.raises(RuntimeError, match="train the policy"):
        guided.train()
    with pytest.raises(DataFileError, match="f.pt.*needs module"):
        build_policy({"guided": {"module": {}}}, "f.pt")


def test_guidance_changes_a_real_policys_heatmap_and_drives_the_rollout_helpers():
    from imanip.evaluation.candidates import candidate_actions
    from imanip.evaluation.rollout import policy_action

    from test_fallback_decoding import _observation

    torch.manual_seed(3)
    policy = VoxelPolicyModule(VoxelPolicy(tiny_config())).eval()
    table = {"toy": ["do the toy task", "stack blocks", "open the top drawer"]}
    guided = InstructionGuidance(policy, table, weight=2.0, plausibility=0.5)
    obs = _observation(policy.policy.config)
    from imanip.evaluation.candidates import observation_batch

    with torch.no_grad():
        plain = policy(observation_batch(policy, obs))["q", "trans"]
        steered = guided(observation_batch(guided, obs))["q", "trans"]
    keep = torch.isfinite(steered)
    assert 0 < int(keep.sum()) < keep.numel(), "the plausibility constraint leaves some voxels out"
    ratio = steered[keep] - plain.float().reshape(steered.shape)[keep]
    assert float(ratio.max() - ratio.min()) > 1e-3, "guidance re-weights the plausible voxels"
    action = policy_action(guided, obs)
    assert action.shape == (9,) and bool(torch.isfinite(action).all())
    ranked = candidate_actions(guided, obs, 3)
    assert torch.allclose(ranked[0], action, atol=1e-6)

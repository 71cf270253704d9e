"""Wrappers own their state: one written outside the library saves and loads through the factory."""

import ast
from pathlib import Path

import pytest
import torch
from imanip.files import DataFileError
from imanip.models import VoxelPolicy, VoxelPolicyModule
from imanip.models.factory import build_policy, policy_state
from imanip.models.wrapper import PolicyWrapper
from model_helpers import tiny_config

MODELS = Path(__file__).resolve().parents[2] / "src" / "imanip" / "models"


class Tempered(PolicyWrapper):
    """A toy decoding rule: the wrapped policy's translation logits divided by a temperature."""

    state_key = "tempered_test"

    def __init__(self, module, temperature):
        super().__init__()
        if temperature <= 0:
            raise ValueError(f"Tempered: temperature must be > 0, got {temperature}")
        self.module, self.temperature = module, float(temperature)
        self.in_keys, self.out_keys, self.q_keys = module.in_keys, module.out_keys, module.q_keys

    def forward(self, td):
        td = self.module(td)
        td.set(self.q_keys["trans"], td.get(self.q_keys["trans"]) / self.temperature)
        return td

    def state(self, member_state):
        return dict(module=member_state(self.module), temperature=self.temperature)

    @classmethod
    def from_state(cls, state, build, source):
        try:
            return cls(build(state["module"], source), state["temperature"])
        except (KeyError, ValueError) as exc:
            raise DataFileError(f"{source}: {exc}") from None


def test_a_wrapper_of_ones_own_round_trips_through_policy_state_and_build_policy():
    torch.manual_seed(0)
    inner = VoxelPolicyModule(VoxelPolicy(tiny_config()))
    state = policy_state(Tempered(inner, 2.0))
    assert set(state) == {"tempered_test"} and state["tempered_test"]["temperature"] == 2.0
    again = build_policy(state)
    assert isinstance(again, Tempered) and again.temperature == 2.0
    a, b = inner.policy.state_dict(), again.module.policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    state["tempered_test"]["temperature"] = -1.0
    with pytest.raises(DataFileError, match=r"f\.pt: Tempered: temperature must be > 0"):
        build_policy(state, "f.pt")


def test_the_shipped_wrappers_are_found_from_a_state_alone_and_keys_are_unique():
    kinds = {"ensemble", "guided"}
    assert PolicyWrapper.kind_in({"ensemble": []}).__name__ == "PolicyEnsemble"
    assert kinds <= set(PolicyWrapper._kinds)
    with pytest.raises(TypeError, match="both claim state key 'ensemble'"):
        type("Another", (PolicyWrapper,), {"state_key": "ensemble"})
    with pytest.raises(DataFileError, match="not a policy state"):
        build_policy({"nothing": 1}, "f.pt")


def test_the_model_package_imports_neither_the_data_nor_the_objectives():
    for path in MODELS.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level >= 2:
                assert (node.module or "").split(".")[0] not in ("data", "objectives", "evaluation", "training"), \
                    f"{path.name} imports ..{node.module}"

"""The base policies shipped under docs/results/policies/ are the ones their results name."""

import json
from pathlib import Path

import pytest

from imanip.files import sha256
from imanip.training.checkpoint import load_policy

ROOT = Path(__file__).resolve().parents[1]
RESULTS = sorted(p for p in (ROOT / "docs" / "results").rglob("*.json")
                 if '"policy_sha256"' in p.read_text(errors="replace"))


def test_the_quickstarts_base_is_shipped_and_named():
    assert ROOT / "docs/results/continual/b2_base_train.json" in RESULTS


@pytest.mark.parametrize("doc", RESULTS, ids=lambda p: p.name)
def test_a_named_policy_is_present_intact_and_loads(doc):
    data = json.loads(doc.read_text())
    path = ROOT / data["policy"]
    assert path.is_file(), f"{doc}: names {data['policy']}, which is missing"
    assert sha256(path) == data["policy_sha256"], f"{path}: its bytes are not the ones {doc.name} measured"
    module, ckpt = load_policy(path)
    assert ckpt.get("skills"), f"{path}: names no skills"
    assert not module.policy.skills, f"{path}: a shared base must have no prompts"

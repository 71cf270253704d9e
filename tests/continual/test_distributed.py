"""Data-parallel training under torchrun (two gloo ranks on CPU)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

# Each test launches torchrun with two processes and trains in each.
pytestmark = pytest.mark.slow

WORKER = Path(__file__).with_name("dist_worker.py")


def torchrun(*args, nproc=2, timeout=300):
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={nproc}", str(WORKER),
           *map(str, args)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                         env={**__import__("os").environ, "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]


def _ranks(out, n=2):
    return [json.loads((out / f"rank{r}.json").read_text()) for r in range(n)]


def test_one_ddp_step_equals_one_step_on_the_union_of_the_ranks_batches(tmp_path):
    """Gradients are averaged: two ranks of batch 2 take the step one process takes on batch 4."""
    from dist_worker import TINY, datasets

    from imanip.objectives.action_loss import KeyframeActionLoss
    from imanip.data.batches import to_policy_batch
    from imanip.models.factory import make_policy

    torchrun("step", tmp_path)
    r0, r1 = (torch.load(tmp_path / f"step_rank{r}.pt", weights_only=False) for r in range(2))
    assert len(r0["drawn"]) == len(r1["drawn"]) == 2, "each rank draws half of the global batch"
    for k in r0["weights"]:
        assert torch.equal(r0["weights"][k], r1["weights"][k]), f"replicas differ at {k}"

    torch.manual_seed(0)
    module = make_policy("cpu", seed=0, **TINY)
    ds = datasets()["s0"]
    rows = ds.data[torch.tensor(r0["drawn"] + r1["drawn"])]
    rows = rows.exclude("index") if "index" in rows.keys() else rows
    cfg = module.policy.config
    batch = to_policy_batch(rows.to_tensordict(), cfg.scene_bounds, cfg.voxel_size, ds.instructions_for(rows["episode"]))
    module.train()
    out = KeyframeActionLoss(module)(batch)
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
    from imanip.training import TrainConfig

    torch.nn.utils.clip_grad_norm_(list(module.parameters()), TrainConfig().grad_clip)
    opt = torch.optim.SGD(module.parameters(), lr=3e-4, momentum=0.9, weight_decay=1e-6)
    opt.step()
    single = module.policy.state_dict()
    for k, v in single.items():
        torch.testing.assert_close(r0["weights"][k], v, atol=1e-6, rtol=1e-4, msg=f"DDP step differs at {k}")


def test_two_rank_run_keeps_replicas_equal_and_resumes_exactly(tmp_path):
    torchrun("run", tmp_path / "full")
    full = _ranks(tmp_path / "full")
    assert [r["world"] for r in full] == [2, 2]
    assert full[0]["digest"] == full[1]["digest"], "the ranks' policies drifted apart"
    same = [{k: v for k, v in st.items() if not k.endswith("seconds")} for st in full[0]["doc"]["stages"]]
    assert same == [{k: v for k, v in st.items() if not k.endswith("seconds")} for st in full[1]["doc"]["stages"]], \
        "every rank holds rank 0's results and the global loss"
    written = json.loads((tmp_path / "full" / "results.json").read_text())
    assert set(written["stages"][1]["success"]) == {"s0", "s1"}
    assert written["stages"][0]["memory"] == {"s0": 8}

    torchrun("run", tmp_path / "part", "--stop", 1, 2)
    assert _ranks(tmp_path / "part")[0]["doc"] == {"stopped_at": [1, 2]}
    torchrun("run", tmp_path / "part", "--resume")
    resumed = _ranks(tmp_path / "part")
    for a, b in zip(full[0]["doc"]["stages"], resumed[0]["doc"]["stages"]):
        assert a["success"] == b["success"] and a["final_loss"] == b["final_loss"]
    assert resumed[0]["digest"] == full[0]["digest"]


def test_a_checkpoint_resumes_only_with_its_number_of_ranks(tmp_path):
    torchrun("run", tmp_path, "--stop", 0, 2)
    from dist_worker import run

    with pytest.raises(ValueError, match="written by 2 rank"):
        run(tmp_path, None, True)

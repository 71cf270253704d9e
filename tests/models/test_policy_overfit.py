import torch
from model_helpers import make_batch, tiny_config

from imanip.models import VoxelPolicy, VoxelPolicyModule
from imanip.objectives import KeyframeActionLoss

ACCURACIES = ["acc_trans", "acc_rot", "acc_grip", "acc_collision"]


def test_tiny_policy_memorises_eight_keyframes():
    torch.manual_seed(0)
    cfg = tiny_config(input_dropout=0.0, attn_dropout=0.0)
    module = VoxelPolicyModule(VoxelPolicy(cfg))
    loss = KeyframeActionLoss(module)
    td = make_batch(batch=8, n=512, seed=1)
    opt = torch.optim.Adam(module.parameters(), lr=3e-3)
    for step in range(600):
        out = loss(td)
        if all(out[k].item() == 1.0 for k in ACCURACIES) and out["loss_trans"].item() < 0.5:
            break
        total = sum(v for k, v in out.items() if k.startswith("loss"))
        opt.zero_grad()
        total.backward()
        opt.step()
    module.eval()
    with torch.no_grad():
        final = loss(td)
    assert {k: final[k].item() for k in ACCURACIES} == {k: 1.0 for k in ACCURACIES}, f"after {step} steps"

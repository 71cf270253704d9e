"""The policy's forward pass and training step with the convolutions that keep the
channels-last layout (oneDNN for pointwise and transposed 3D convolutions too,
:mod:`imanip.models.conv`) against the previous choice (oneDNN for 3^3 kernels only,
PyTorch's own pointwise and transposed kernels), one process, windows alternated; prints
one JSON object.

    python benchmarks/layout_ab.py --threads 1            # an evaluation worker's forward
    python benchmarks/layout_ab.py --threads 2 --train    # + the training step at batch 1 and 4

Both arms share the weights, so their outputs are compared too (largest difference).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path

import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_step import RECIPE, alternated_rates, make_trainer, synthetic_batch  # noqa: E402

from imanip.hardware import hardware  # noqa: E402
from imanip.models import PolicyConfig, VoxelPolicy, VoxelPolicyModule  # noqa: E402
from imanip.models import conv  # noqa: E402


class _PreviousConv3d(nn.Conv3d):
    """The choice before: oneDNN for kernels larger than one voxel only."""

    def forward(self, x):
        if max(self.kernel_size) > 1 and x.dim() == 5 and conv._onednn_ready(x):
            return torch.mkldnn_convolution(x, self.weight, self.bias, self.padding, self.stride, self.dilation,
                                            self.groups)
        return nn.Conv3d.forward(self, x)


def previous_layout(policy: nn.Module) -> nn.Module:
    """A copy of ``policy`` whose convolutions make the previous choice."""
    other = copy.deepcopy(policy)
    for m in other.modules():
        if isinstance(m, conv.ConvTranspose3d):
            m.__class__ = nn.ConvTranspose3d
        elif isinstance(m, nn.Conv3d):
            m.__class__ = _PreviousConv3d if isinstance(m, conv.Conv3d) and max(m.kernel_size) > 1 else nn.Conv3d
    return other


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seconds", type=float, default=20.0, help="timed seconds per arm and measurement")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--train", action="store_true", help="also time the training step at batch 1 and 4")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = PolicyConfig.cpu(**RECIPE)
    ours = VoxelPolicy(cfg)
    before = previous_layout(ours)
    out = {"hardware": hardware(), "threads": args.threads, "policy_settings": RECIPE}
    modules = {"channels_last_kept": VoxelPolicyModule(ours).eval(), "previous": VoxelPolicyModule(before).eval()}
    td = synthetic_batch(cfg, 1)
    with torch.no_grad():
        a, b = (m(td.clone()) for m in modules.values())
        out["forward_max_abs_diff"] = max(float((a["q", k] - b["q", k]).abs().max()) for k in ("trans", "rot", "grip"))
        arms = {name: ((lambda m: (lambda t: m(t)))(m), td) for name, m in modules.items()}
        med, rates = alternated_rates(arms, args.seconds, args.rounds)
    out["forward_b1"] = {"per_s_median": med, "windows": rates,
                         "ratio": round(med["channels_last_kept"] / med["previous"], 3)}
    if args.train:
        steps = {"channels_last_kept": make_trainer(ours.train())[0], "previous": make_trainer(before.train())[0]}
        for batch in (1, 4):
            td = synthetic_batch(cfg, batch)
            med, rates = alternated_rates({k: (s, td) for k, s in steps.items()}, args.seconds, args.rounds)
            out[f"train_step_b{batch}"] = {"steps_per_s_median": med, "windows": rates,
                                           "ratio": round(med["channels_last_kept"] / med["previous"], 3)}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Offline match of a trained policy on keyframe frames only: the states the robot stands
in during closed loop (the first sample of each keyframe; demo-augmentation frames left
out). Prints one JSON object per skill and set, then writes them all to ``--out``.

    python benchmarks/keyframe_match.py runs/base5/policy.pt --out match.json
"""

from __future__ import annotations

import argparse
import json

import torch

from imanip.data.dataset import KeyframeDataset
from imanip.evaluation.grounding import instruction_sensitivity
from imanip.evaluation.offline import action_match
from imanip.training.checkpoint import load_policy


def keyframe_frames(ds: KeyframeDataset, episodes: int = 0) -> KeyframeDataset:
    ep, kf = ds.data["episode"].reshape(-1), ds.data["keyframe_idx"].reshape(-1)
    first = torch.ones(len(ds), dtype=torch.bool)
    first[1:] = (ep[1:] != ep[:-1]) | (kf[1:] != kf[:-1])
    if episodes:
        first &= ep < episodes
    return ds.take(first)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--skills", default="close_jar,open_drawer,sweep_to_dustpan,meat_off_grill,turn_tap")
    p.add_argument("--data-dir", default="runs/data")
    p.add_argument("--train", default="20demos_seed0", help="training datasets' suffix")
    p.add_argument("--heldout", default="5demos_seed5000", help="held-out datasets' suffix")
    p.add_argument("--train-episodes", type=int, default=5, help="first N training demos (0: all)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default="")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    module, _ = load_policy(args.checkpoint)
    module.eval()
    out = {}
    for split, suffix, episodes in (("train", args.train, args.train_episodes), ("heldout", args.heldout, 0)):
        for skill in [s for s in args.skills.split(",") if s]:
            ds = keyframe_frames(KeyframeDataset.load(f"{args.data_dir}/{skill}_{suffix}"), episodes)
            row = {k: round(v, 3) for k, v in action_match(module, ds, batch=16).items()}
            row["instruction"] = instruction_sensitivity(module, ds)
            out[f"{split}/{skill}"] = row
            print(json.dumps({f"{split}/{skill}": out[f"{split}/{skill}"]}), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

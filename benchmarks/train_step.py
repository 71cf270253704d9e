"""Training-step throughput of the voxel policy on synthetic keyframes; prints one JSON object.

    python benchmarks/train_step.py            # cpu at batch 1 and 4 (with and without the
                                               # learning changes), voxeliser, paper (guarded)
    python benchmarks/train_step.py --no-paper
    python benchmarks/train_step.py --reference  # the cpu policy against a PerAct-shaped
                                                 # network of the same size, one run, ratios
    python benchmarks/train_step.py --layouts    # cheaper layouts of the cpu size, ratios
    python benchmarks/train_step.py --compile    # eager against torch.compile (inductor)

One step = voxelise a 16k-point cloud per sample (one 128x128 camera), forward,
the four cross-entropy losses, backward, Adam. ``paper`` runs in a child process under
``--paper-timeout``; it uses a token-embedding stand-in of CLIP's shape (77 x 512),
since CLIP weights are not shipped. Timings on a shared machine vary with its load
(two busy threads elsewhere can cut throughput tenfold): each rate is reported as the
median and the best of several windows, with the load average before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import torch
from tensordict import TensorDict

from imanip.models import PolicyConfig, TokenEmbeddingLanguageEncoder, VoxelPolicy, VoxelPolicyModule, Voxelizer
from imanip.models.autocast import autocast_dtype, cpu_has_native_bf16
from imanip.models.voxel_encoder import GroupNorm3d
from imanip.objectives import KeyframeActionLoss
from imanip.transforms import SE3Augmentation

POINTS = 128 * 128


def synthetic_batch(cfg: PolicyConfig, batch: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor(cfg.scene_bounds[:3]), torch.tensor(cfg.scene_bounds[3:])
    points = lo + torch.rand(batch, POINTS, 3, generator=g) * (hi - lo)
    v = cfg.voxel_size
    trans_idx = torch.randint(0, v, (batch, 3), generator=g)
    position = lo + (trans_idx + torch.rand(batch, 3, generator=g)) * (hi - lo) / v
    return TensorDict(
        {
            "obs": {
                "points": points,
                "colors": torch.randint(0, 256, (batch, POINTS, 3), dtype=torch.uint8, generator=g),
                "low_dim": torch.rand(batch, cfg.proprio_dim, generator=g),
            },
            "instruction": ["pick up the red cube and put it in the drawer"] * batch,
            "action": {
                "trans_idx": trans_idx,
                "position": position,
                "rot_idx": torch.randint(0, cfg.rotation_bins, (batch, 3), generator=g),
                "grip": torch.randint(0, 2, (batch,), generator=g),
                "collision": torch.randint(0, 2, (batch,), generator=g),
            },
        },
        batch_size=[batch],
    )


def make_adam(params):
    try:
        return torch.optim.Adam(params, lr=3e-4, fused=True), "adam(fused)"
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=3e-4), "adam"


def make_trainer(policy: VoxelPolicy):
    loss = KeyframeActionLoss(VoxelPolicyModule(policy))
    opt, name = make_adam(policy.parameters())

    def step(td):
        out = loss(td)
        total = out["loss_trans"] + out["loss_rot"] + out["loss_grip"] + out["loss_collision"]
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()

    return step, name


def steps_per_second(step, td, warmup: int, seconds: float, windows: int = 5) -> dict:
    """Median and best of ``windows`` timed windows: on a shared machine the best window
    is the closest to the uncontended rate, the median to what a run sees."""
    for _ in range(warmup):
        step(td)
    rates = []
    for _ in range(windows):
        n, start = 0, time.perf_counter()
        while True:
            step(td)
            n += 1
            elapsed = time.perf_counter() - start
            if elapsed >= seconds / windows and n >= 3:
                break
        rates.append(n / elapsed)
    rates.sort()
    return {"median": round(rates[len(rates) // 2], 2), "best": round(rates[-1], 2)}


def time_ms(fn, repeats: int) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1e3


#: the cpu size without the three learning changes (PerAct's own conv stacks and heads)
PERACT_HEADS = dict(conv_norm=None, proprio_to_heads=False, head_norm=False, local_features=False)


def bench_cpu(seconds: float, **overrides) -> dict:
    torch.manual_seed(0)
    cfg = PolicyConfig.cpu(**overrides)
    policy = VoxelPolicy(cfg).train()
    step, opt_name = make_trainer(policy)
    out = {
        "config": "cpu",
        "autocast": cfg.autocast,
        "autocast_here": str(autocast_dtype(cfg.autocast, torch.device("cpu"))),
        "cpu_native_bf16": cpu_has_native_bf16(),
        "optimizer": opt_name,
        "params": sum(p.numel() for p in policy.parameters()),
        "points_per_sample": POINTS,
    }
    for b in (1, 4):
        out[f"steps_per_s_b{b}"] = steps_per_second(step, synthetic_batch(cfg, b), 3, seconds)
    aug = SE3Augmentation(cfg.scene_bounds, cfg.voxel_size)
    td = synthetic_batch(cfg, 1)
    td["action", "position"] = torch.zeros(1, 3) + torch.tensor(cfg.scene_bounds[:3]) + 0.3
    td["action", "quaternion"] = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    out["augmentation_ms_b1"] = round(time_ms(lambda: aug(td), 20), 3)
    return out


def bench_groupnorm(seconds: float) -> dict:
    """The cpu size at batch 4 with GroupNorm on channels-last tensors as it runs here and
    with every dtype normalised on a contiguous copy, windows interleaved (same load)."""
    torch.manual_seed(0)
    cfg = PolicyConfig.cpu()
    policy = VoxelPolicy(cfg).train()
    step, _ = make_trainer(policy)
    td = synthetic_batch(cfg, 4)
    default = GroupNorm3d.round_trip_dtypes
    arms = {"as_configured": default, "round_trip_all_dtypes": default + (torch.float32,)}
    rates: dict = {name: [] for name in arms}
    try:
        for name, dtypes in arms.items():  # warm both paths
            GroupNorm3d.round_trip_dtypes = dtypes
            step(td)
        for _ in range(5):
            for name, dtypes in arms.items():
                GroupNorm3d.round_trip_dtypes = dtypes
                rates[name].append(steps_per_second(step, td, 0, seconds / 5, windows=1)["median"])
    finally:
        GroupNorm3d.round_trip_dtypes = default
    out = {name: {"median": sorted(r)[len(r) // 2], "best": max(r)} for name, r in rates.items()}
    out["round_trip_dtypes"] = [str(d) for d in default]
    out["step_ratio_as_configured_vs_round_trip"] = round(
        out["round_trip_all_dtypes"]["median"] / out["as_configured"]["median"], 3)
    return out


def make_reference_trainer(cfg: PolicyConfig, attention: str = "peract"):
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # the reference sits beside this script
    from peract_reference import PerActReference, reference_loss

    net = PerActReference(cfg, attention=attention).train()
    opt, name = make_adam(net.parameters())

    def step(td):
        loss = reference_loss(net, td)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return step, name, sum(p.numel() for p in net.parameters())


#: the base recipe's policy settings (docs/results/continual/base5_train.json): no dropout,
#: as the reference has none
RECIPE = dict(input_dropout=0.0, attn_dropout=0.0)


def alternated_rates(arms: dict, seconds: float, rounds: int) -> tuple[dict, dict]:
    """``{name: (step, batch)}`` -> (median steps/s per arm, every window's rate): each arm
    warmed twice, then one window per arm per round, so that all see the same load."""
    for step, td in arms.values():
        for _ in range(2):
            step(td)
    rates = {name: [] for name in arms}
    for _ in range(rounds):
        for name, (step, td) in arms.items():
            rates[name].append(steps_per_second(step, td, 0, seconds / rounds, windows=1)["median"])
    return {k: sorted(r)[len(r) // 2] for k, r in rates.items()}, rates


def bench_reference(seconds: float, rounds: int = 5) -> dict:
    """The cpu policy's step (the base recipe's settings) against the PerAct-shaped
    reference's (benchmarks/peract_reference.py), with PerAct's attention widths and with
    the policy's, on the same synthetic batches, windows alternated so all see the same load."""
    torch.manual_seed(0)
    cfg = PolicyConfig.cpu(**RECIPE)
    policy = VoxelPolicy(cfg).train()
    ours, ours_opt = make_trainer(policy)
    arms = {"imanip_cpu": ours}
    out = {"policy_settings": RECIPE, "optimizer": {"imanip_cpu": ours_opt},
           "params": {"imanip_cpu": sum(p.numel() for p in policy.parameters())},
           "autocast_here": str(autocast_dtype(cfg.autocast, torch.device("cpu")))}
    for name, attention in (("peract_reference", "peract"), ("peract_reference_policy_widths", "policy")):
        arms[name], out["optimizer"][name], out["params"][name] = make_reference_trainer(cfg, attention)
    for b in (1, 4):
        td = synthetic_batch(cfg, b)
        med, rates = alternated_rates({name: (step, td) for name, step in arms.items()}, seconds, rounds)
        out[f"b{b}"] = {"steps_per_s_median": med, "steps_per_s_windows": rates,
                        **{f"ratio_imanip_over_{k}": round(med["imanip_cpu"] / med[k], 3) for k in arms if k != "imanip_cpu"}}
    return out


#: cheaper layouts of the cpu size at the recipe's settings: the full-resolution 3^3
#: convolutions (UNet levels, stem, decoder fusion) are most of a step (torch.profiler)
LAYOUTS = {
    "recipe": {},
    "one_unet_level": dict(unet_channels=(16,)),
    "one_level_fuse1": dict(unet_channels=(16,), fuse_kernel=1),
    "one_level_fuse1_stem1": dict(unet_channels=(16,), fuse_kernel=1, stem_kernel=1),
    # the up paths add their skip features instead of concatenating them: the two
    # full-resolution fusions read 16 channels instead of 32
    "skip_sum": dict(skip_fusion="sum"),
}


def bench_layouts(seconds: float, rounds: int = 4) -> dict:
    """Steps/s at batch 4 of each layout in :data:`LAYOUTS`, windows alternated."""
    arms, params = {}, {}
    for name, over in LAYOUTS.items():
        torch.manual_seed(0)
        cfg = PolicyConfig.cpu(**RECIPE, **over)
        policy = VoxelPolicy(cfg).train()
        params[name] = sum(p.numel() for p in policy.parameters())
        arms[name] = (make_trainer(policy)[0], synthetic_batch(cfg, 4))
    med, rates = alternated_rates(arms, seconds, rounds)
    return {"batch": 4, "layouts": {k: {kk: list(vv) if isinstance(vv, tuple) else vv for kk, vv in v.items()}
                                    for k, v in LAYOUTS.items()},
            "params": params, "steps_per_s_median": med, "steps_per_s_windows": rates,
            "ratio_over_recipe": {k: round(v / med["recipe"], 3) for k, v in med.items()}}


def bench_compile(seconds: float) -> dict:
    """The recipe's step at batch 4 eager and with torch.compile (inductor) on the voxel UNet,
    patch embedding, PerceiverIO and decoder; the compiled arm's first step holds its compile."""
    out = {}
    for name in ("eager", "compiled"):
        torch.manual_seed(0)
        cfg = PolicyConfig.cpu(**RECIPE)
        policy = VoxelPolicy(cfg).train()
        if name == "compiled":
            for part in ("voxel_encoder", "patchify", "perceiver", "decoder"):
                getattr(policy, part).compile(dynamic=False)
        step, _ = make_trainer(policy)
        td = synthetic_batch(cfg, 4)
        start = time.perf_counter()
        step(td)
        first = time.perf_counter() - start
        out[name] = {"first_step_s": round(first, 2), "steps_per_s": steps_per_second(step, td, 2, seconds)}
    out["ratio_compiled_over_eager"] = round(out["compiled"]["steps_per_s"]["median"]
                                             / out["eager"]["steps_per_s"]["median"], 3)
    return out


def bench_voxelizer() -> dict:
    out = {}
    for v in (32, 100):
        cfg = PolicyConfig.cpu()
        vox = Voxelizer(cfg.scene_bounds, v)
        td = synthetic_batch(cfg, 1)
        pts, cols = td["obs", "points"], td["obs", "colors"]
        out[str(v)] = round(time_ms(lambda: vox(pts, cols), 20 if v == 32 else 5), 3)
    return out


def paper_child() -> None:
    """One (then, if quick enough, a second) paper-size step; prints JSON."""
    torch.manual_seed(0)
    cfg = PolicyConfig.paper()
    policy = VoxelPolicy(cfg, language_encoder=TokenEmbeddingLanguageEncoder(512, 77)).train()
    step, opt_name = make_trainer(policy)
    td = synthetic_batch(cfg, 1)
    start = time.perf_counter()
    step(td)
    first = time.perf_counter() - start
    result = {"first_step_s": round(first, 2), "optimizer": opt_name, "autocast": cfg.autocast}
    result["params"] = sum(p.numel() for p in policy.parameters())
    print(json.dumps(result), flush=True)  # in case the second step runs out of time
    start = time.perf_counter()
    step(td)
    result["step_s"] = round(time.perf_counter() - start, 2)
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    print(json.dumps(result), flush=True)


def bench_paper(timeout: float) -> dict:
    info = {
        "config": "paper",
        "batch": 1,
        "language": "token-embedding stand-in of CLIP's shape (77 x 512)",
        "timeout_s": timeout,
    }
    try:
        proc = subprocess.run(
            [sys.executable, __file__, "--paper-child", "--threads", str(torch.get_num_threads())],
            capture_output=True,
            text=True,
            timeout=timeout,
        )
        stdout, status = proc.stdout, "ok" if proc.returncode == 0 else f"exit {proc.returncode}"
        if proc.returncode != 0:
            info["stderr_tail"] = proc.stderr[-400:]
    except subprocess.TimeoutExpired as err:
        stdout = err.stdout.decode() if isinstance(err.stdout, bytes) else (err.stdout or "")
        status = "timeout"
    lines = [line for line in stdout.splitlines() if line.startswith("{")]
    if lines:
        info.update(json.loads(lines[-1]))
    info["status"] = status
    return info


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paper", dest="paper", action="store_true", default=True, help="time the paper size (default)")
    parser.add_argument("--no-paper", dest="paper", action="store_false")
    parser.add_argument("--paper-timeout", type=float, default=300.0, help="seconds allowed for the paper child")
    parser.add_argument("--seconds", type=float, default=10.0, help="timed seconds per cpu measurement")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    parser.add_argument("--reference", action="store_true",
                        help="only the cpu policy against the PerAct-shaped reference, both batch sizes")
    parser.add_argument("--compile", action="store_true",
                        help="only the recipe's step eager against torch.compile's, batch 4 (compiles for minutes)")
    parser.add_argument("--layouts", action="store_true",
                        help="only the cpu size's cheaper layouts (LAYOUTS) against the recipe's, batch 4")
    parser.add_argument("--paper-child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.paper_child:
        paper_child()
        return
    result = {"torch": torch.__version__, "threads": torch.get_num_threads(), "load_avg_1m_start": os.getloadavg()[0]}
    if args.compile:
        result["compile"] = bench_compile(args.seconds)
        result["load_avg_1m_end"] = os.getloadavg()[0]
        print(json.dumps(result))
        return
    if args.layouts:
        result["layouts"] = bench_layouts(args.seconds)
        result["load_avg_1m_end"] = os.getloadavg()[0]
        print(json.dumps(result))
        return
    if args.reference:
        result["reference"] = bench_reference(args.seconds)
        result["load_avg_1m_end"] = os.getloadavg()[0]
        print(json.dumps(result))
        return
    result["cpu"] = bench_cpu(args.seconds)
    # Same run, same load: what GroupNorm and the proprio/LayerNorm heads cost.
    result["cpu_without_learning_changes"] = bench_cpu(args.seconds, **PERACT_HEADS)
    result["learning_changes_step_ratio_b1"] = round(
        result["cpu"]["steps_per_s_b1"]["median"] / result["cpu_without_learning_changes"]["steps_per_s_b1"]["median"], 3)
    result["groupnorm_channels_last_b4"] = bench_groupnorm(args.seconds)
    result["voxelizer_ms_16k_points"] = bench_voxelizer()
    result["paper"] = bench_paper(args.paper_timeout) if args.paper else {"status": "skipped"}
    result["peak_rss_mb"] = {
        "self": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "children": round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, 1),
    }
    result["load_avg_1m_end"] = os.getloadavg()[0]
    print(json.dumps(result))


if __name__ == "__main__":
    main()

"""Does the policy learn? Train on recorded demos and print the learning curve as JSON.

    python benchmarks/learning.py --skills turn_tap --demos 1 --steps 400 --no-augment
    python benchmarks/learning.py --skills turn_tap,open_drawer --steps 2000 \\
        --eval-at 500,1000,1500 --heldout-demos 5 --episodes 10

It trains the policy with the stage every entry point builds (``imanip.training.stage.build_stage``: keyframe-balanced
``KeyframeBatches``, ``KeyframeActionLoss``, SE(3) augmentation unless ``--no-augment``)
and prints, one JSON object per line:

* ``{"curve": ...}`` every ``--log-every`` steps: wall seconds of training, the mean loss
  per head and the gradient norm over the window;
* ``{"eval": ...}`` at each ``--eval-at`` step and at the end: the offline match per head
  (translation within one voxel, rotation within one bin, gripper, collision, all) on
  the training samples and, with ``--heldout-demos N``, on N demos per skill recorded from
  seeds the training demos never used (``--heldout-seed``); ``train_keyframes`` and
  ``heldout_keyframes`` repeat it on the keyframe observations alone, the states a
  closed-loop rollout stands in, with ``stays``: how often the policy sends the tool to
  where it already stands although its target is elsewhere (what ends rollouts "stuck");
  ``instruction`` tells on those keyframe observations whether the policy reads its
  instruction (:mod:`imanip.evaluation.grounding`): ``moved``, the fraction whose
  predicted voxel moves by more than two voxels when the instruction names another
  variation of the skill, and ``first_keyframe``, the translation match on the first
  keyframe, where only the instruction says which object comes first;
* last, the summary: ``{"train": {...}, "heldout": {...}, "closed_loop": {skill: rate},
  "curve": [...], "evals": [...], ...}``; ``closed_loop`` with ``--episodes N`` (N
  closed-loop episodes per skill on the evaluation seeds, disjoint from both).

Demos are recorded once into ``--data-dir`` (the experiments' cache layout) unless
``--data`` names dataset folders. ``--set key=value`` overrides a ``PolicyConfig`` field
(the configuration tree's ``policy.key``; ``--set train.key=value`` any ``TrainConfig`` field
its flags leave, e.g. ``train.min_lr_fraction``, ``train.low_dim_position``)
(``--set conv_norm=none --set proprio_to_heads=false --set head_norm=false --set
local_features=false --set language_film=false`` is PerAct's own architecture; ``--max-yaw-deg 45`` its yaw
augmentation). ``--mirror P`` reflects that share of the samples left-to-right with the
instruction's sides swapped (:mod:`imanip.transforms.mirror`); ``--variation-order
cycled`` records seed ``s`` in variation ``s % count``; ``--ema DECAY`` evaluates and saves
the moving average of the weights (:mod:`imanip.training.averaging`), with the raw
weights' held-out keyframe match beside it under ``raw`` (and their closed loop with
``--raw-episodes N``); ``--trans-sigma S`` / ``--rot-sigma S`` train the translation and
rotation heads on Gaussian targets of S voxels / bins (:mod:`imanip.objectives.soft_targets`).
With ``--checkpoint PATH`` the run is resumable (``--resume``), and
``--stop-at N`` ends a call at step N on the full run's schedule (A/B tests that continue
the better arm).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

from imanip.data.choices import VARIATION_ORDERS
from imanip.evaluation.offline import keyframe_observations, subsample
from imanip.training.callbacks import TrainerCallback

HEADS = ("loss_trans", "loss_rot", "loss_grip", "loss_collision", "loss_offset")


def parse_value(text: str):
    low = text.lower()
    if low in ("none", "null"):
        return None
    if low in ("true", "false"):
        return low == "true"
    from imanip.config_tree import parse_number

    return parse_number(text)


#: the TrainConfig fields this script's flags set (``--set train.NAME`` refuses them, naming the flag)
TRAIN_FLAGS = {
    "steps": "--steps", "batch_size": "--batch-size", "lr": "--lr", "weight_decay": "--weight-decay",
    "optimizer": "--optimizer", "warmup_steps": "--warmup", "schedule": "--schedule", "grad_clip": "--grad-clip",
    "augment": "--no-augment", "max_yaw_deg": "--max-yaw-deg", "translation_fraction": "--translation-fraction",
    "seed": "--seed", "ema_decay": "--ema", "mirror": "--mirror", "colour_swap": "--colour-swap", "trans_sigma": "--trans-sigma",
    "rot_sigma": "--rot-sigma", "checkpoint_every": "--checkpoint-every", "progress": "(its JSON lines)",
}


def tree_overrides(pairs) -> tuple[dict, dict]:
    """``--set`` pairs -> (TrainConfig options, PolicyConfig options): ``train.NAME=V`` and
    ``policy.NAME=V`` as the configuration tree types them (:mod:`imanip.config_tree`, what
    ``imanip train --set`` reads); a plain ``NAME=V`` is a PolicyConfig field (this script's
    shorthand)."""
    from imanip.config_tree import stage_options

    dotted = [p for p in pairs if "." in p.partition("=")[0]]
    try:
        train, policy = stage_options(dotted, {"train": TRAIN_FLAGS, "policy": {"size": "--config"}}, "learning.py")
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    plain = policy_overrides([p for p in pairs if p not in dotted])
    twice = sorted(set(plain) & set(policy))
    if twice:
        raise SystemExit(f"learning.py: --set {twice[0]} and --set policy.{twice[0]} both given")
    return train, dict(policy, **plain)


def policy_overrides(pairs) -> dict:
    from imanip.models.config import PolicyConfig

    defaults = PolicyConfig()
    fields = {f.name for f in dataclasses.fields(PolicyConfig)}
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise SystemExit(f"learning.py: --set expects key=value, got {pair!r}")
        if key not in fields:
            raise SystemExit(f"learning.py: --set {key}: not a PolicyConfig field; known: {', '.join(sorted(fields))}")
        # tuple fields (unet_channels, scene_bounds) take comma-separated values: 16 or 16,32
        tupled = isinstance(getattr(defaults, key), tuple)
        out[key] = tuple(parse_value(v) for v in value.split(",")) if tupled else parse_value(value)
    return out


def load_sets(args):
    from imanip.data.dataset import KeyframeDataset
    from imanip.data.recovery import recovery_config
    from imanip.data.demo_cache import prepare_datasets

    if args.data:
        train = [KeyframeDataset.load(d) for d in args.data]
    else:
        skills = [s.strip() for s in args.skills.split(",") if s.strip()]
        if not skills:
            raise SystemExit("learning.py: give --skills or --data")
        recorded = prepare_datasets(skills, args.record_demos, args.data_dir, seed=0,
                                    variations_per_scene=args.variations_per_scene,
                                    variation_order=args.variation_order,
                                    recovery=recovery_config(args.recovery))
        train = [recorded[s] for s in skills]
    if args.demos:
        train = [d.first_episodes(args.demos) for d in train]
    if args.drop_recovery:
        train = [d.without_recovery() for d in train]
    held = []
    if args.heldout_demos:
        skills = [d.skill for d in train]
        recorded = prepare_datasets(skills, args.heldout_demos, args.data_dir, seed=args.heldout_seed)
        held = [recorded[s] for s in skills]
    return train, held


def match_over(module, sets) -> dict:
    from imanip.evaluation.offline import HEADS as MATCH_HEADS
    from imanip.evaluation.offline import action_match

    per = {d.skill: action_match(module, d, batch=16) for d in sets}
    n = sum(r["samples"] for r in per.values())
    out = {h: round(sum(r[h] * r["samples"] for r in per.values()) / max(n, 1), 4) for h in MATCH_HEADS}
    out["position_error_m"] = round(sum(r["position_error_m"] * r["samples"] for r in per.values()) / max(n, 1), 4)
    away = sum(r["away"] for r in per.values())
    out["stays"] = round(sum(r["stays"] * r["away"] for r in per.values()) / max(away, 1), 4)
    out["samples"] = n
    out["per_skill_all"] = {s: round(r["all"], 4) for s, r in per.items()}
    return out


def instruction_over(module, sets) -> dict:
    from imanip.evaluation.grounding import instruction_sensitivity

    per = {d.skill: instruction_sensitivity(module, d) for d in sets}

    def mean(key, weight):
        rows = [r for r in per.values() if r[key] is not None]
        total = sum(r[weight] for r in rows)
        return round(sum(r[key] * r[weight] for r in rows) / total, 4) if total else None

    return dict(moved=mean("moved", "samples"), first_keyframe=mean("first_keyframe", "first_keyframes"),
                per_skill=per)


class Watch(TrainerCallback):
    """The run's curve (loss terms per window) and its offline evaluations at ``eval_at``, kept in
    the trainer's checkpoint; ``train_s`` counts the training steps' time, not the evaluations'."""

    state_key = "learning"

    def __init__(self, module, args, train_sets, held_sets, eval_at):
        self.module, self.args, self.eval_at = module, args, eval_at
        limit, seed = args.eval_samples, args.seed
        self.sets = dict(train=[subsample(d, limit, seed) for d in train_sets],
                         heldout=[subsample(d, limit, seed) for d in held_sets],
                         train_keyframes=[k for k in (keyframe_observations(d, limit, seed) for d in train_sets) if k],
                         heldout_keyframes=[k for k in (keyframe_observations(d, limit, seed) for d in held_sets) if k])
        self.curve, self.evals, self.window, self.train_s = [], [], [], 0.0
        self.trainer, self.keep_raw, self.raw = None, False, None

    def state_dict(self) -> dict:
        return dict(curve=self.curve, evals=self.evals)

    def load_state_dict(self, state) -> None:
        state = state or {}
        self.curve, self.evals = list(state.get("curve", [])), list(state.get("evals", []))
        self.train_s = self.curve[-1]["train_s"] if self.curve else 0.0

    def begin(self) -> None:
        self.t0 = time.perf_counter()

    def after_step(self, trainer, step: int, scalars: dict) -> None:
        self.train_s += time.perf_counter() - self.t0
        self.window.append(scalars)
        if step % self.args.log_every == 0 or step == trainer.config.steps:
            row = dict(step=step, train_s=round(self.train_s, 1))
            for key in ("loss",) + HEADS + ("loss_contrast", "contrast_p", "grad_norm"):
                values = [w[key] for w in self.window if key in w]
                if values:
                    row[key] = round(sum(values) / len(values), 4)
            row["grad_norm_max"] = round(max((w.get("grad_norm", 0.0) for w in self.window), default=0.0), 3)
            self.curve.append(row)
            self.window = []
            print(json.dumps({"curve": row}), flush=True)
        if step in self.eval_at and step not in {e["step"] for e in self.evals}:
            self.evaluate(step)
            self.module.train()
        if self.keep_raw and step == trainer.config.steps:
            self.raw = {n: p.detach().clone() for n, p in self.module.named_parameters()}
        self.t0 = time.perf_counter()

    def evaluate(self, step: int) -> None:
        module, sets, trainer = self.module, self.sets, self.trainer
        with trainer.averaged():  # with --ema the averaged weights, else the raw ones
            row = dict(step=step, train_s=round(self.train_s, 1), train=match_over(module, sets["train"]))
            for name in ("train_keyframes", "heldout", "heldout_keyframes"):
                if sets[name]:
                    row[name] = match_over(module, sets[name])
            if sets["train_keyframes"]:
                row["instruction"] = dict(train=instruction_over(module, sets["train_keyframes"]))
                if sets["heldout_keyframes"]:
                    row["instruction"]["heldout"] = instruction_over(module, sets["heldout_keyframes"])
        if trainer.average is not None and sets["heldout_keyframes"]:
            # the raw weights beside the average, on the numbers that decide
            row["raw"] = dict(heldout_keyframes=match_over(module, sets["heldout_keyframes"]),
                              instruction=dict(heldout=instruction_over(module, sets["heldout_keyframes"])))
        self.evals.append(row)
        print(json.dumps({"eval": row}), flush=True)

    @contextlib.contextmanager
    def raw_weights(self):
        """The module with the weights the last step left, before the average replaced them."""
        import torch

        params = dict(self.module.named_parameters())
        kept = {n: p.detach().clone() for n, p in params.items()}
        with torch.no_grad():
            for n, value in self.raw.items():
                params[n].copy_(value)
        try:
            yield
        finally:
            with torch.no_grad():
                for n, value in kept.items():
                    params[n].copy_(value)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--skills", default="", help="comma-separated skills (recorded into --data-dir once)")
    p.add_argument("--data", nargs="*", default=[], help="dataset folders instead of --skills")
    p.add_argument("--data-dir", default="runs/data")
    p.add_argument("--record-demos", type=int, default=20, help="demos recorded per skill (the cache's size)")
    p.add_argument("--demos", type=int, default=0, help="train on the first N demos of each skill (0: all)")
    p.add_argument("--variations-per-scene", type=int, default=1,
                   help="record each training scene in this many variations (same layout, other instruction)")
    p.add_argument("--variation-order", default="drawn", choices=VARIATION_ORDERS,
                   help="each training scene's variation: the one its seed draws, or seed %% count")
    p.add_argument("--recovery", type=int, default=0,
                   help="record with this many recovery detours per keyframe (imanip.data.recovery; 0: none)")
    p.add_argument("--drop-recovery", action="store_true", help="train without the datasets' recovery samples")
    p.add_argument("--heldout-demos", type=int, default=0)
    p.add_argument("--heldout-seed", type=int, default=5000)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--eval-at", default="", help="comma-separated steps for offline evaluations")
    p.add_argument("--eval-samples", type=int, default=300, help="at most this many samples per skill and set")
    p.add_argument("--log-every", type=int, default=50)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--warmup", type=int, default=100)
    p.add_argument("--schedule", default="cosine", choices=("cosine", "constant"))
    p.add_argument("--optimizer", default="adam", choices=("adam", "adamw", "sgd"))
    p.add_argument("--weight-decay", type=float, default=1e-6)
    p.add_argument("--grad-clip", type=float, default=1.0)
    p.add_argument("--ema", type=float, default=None, metavar="DECAY",
                   help="evaluate and save the moving average of the weights with this decay (e.g. 0.999)")
    p.add_argument("--raw-episodes", type=int, default=0,
                   help="with --ema, also run this many closed-loop episodes per skill on the last raw weights")
    p.add_argument("--trans-sigma", type=float, default=0.0,
                   help="Gaussian translation targets of this many voxels (0: one-hot, as PerAct)")
    p.add_argument("--rot-sigma", type=float, default=0.0,
                   help="Gaussian rotation targets of this many bins, wrapped (0: one-hot)")
    p.add_argument("--instruction-contrast", type=float, default=0.0, metavar="WEIGHT",
                   help="weight of the instruction contrast (imanip.objectives.instruction_contrast: the target's "
                        "unlikelihood under another instruction of the skill); 0: off")
    p.add_argument("--contrast-samples", type=int, default=0,
                   help="contrast at most this many samples of each batch (0: all); the curve's contrast_p "
                        "averages batches that had none as 0")
    p.add_argument("--no-augment", action="store_true")
    p.add_argument("--max-yaw-deg", type=float, default=0.0, help="SE(3) augmentation yaw range in degrees (PerAct: 45)")
    p.add_argument("--translation-fraction", type=float, default=0.125, help="SE(3) augmentation's shift, of the bounds")
    p.add_argument("--mirror", type=float, default=0.0,
                   help="reflect this share of the samples left-to-right (left/right swapped in the instruction)")
    p.add_argument("--colour-swap", type=float, default=0.0,
                   help="trade the named colour with another one in the scene, image and words, in this share "
                        "of the samples whose instruction names a colour (imanip.transforms.colour_swap)")
    p.add_argument("--balance", default="keyframe", choices=("keyframe", "uniform"))
    p.add_argument("--keyframe-share", type=float, default=None,
                   help="share of each keyframe group's draws on its keyframe observation (default: uniform in the group)")
    p.add_argument("--arrival-radius", type=float, default=None,
                   help="never draw demo-augmentation frames within this many metres of their target keyframe")
    p.add_argument("--config", default="cpu", choices=("cpu", "paper"))
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: all cores)")
    p.add_argument("--episodes", type=int, default=0, help="closed-loop episodes per skill at the end")
    p.add_argument("--max-keyframes", type=int, default=25)
    p.add_argument("--eval-workers", type=int, default=0, help="closed-loop worker processes (0: one per core)")
    p.add_argument("--candidates", type=int, default=1,
                   help="closed-loop fallback decoding over this many ranked keyframes (1: greedy, as PerAct)")
    p.add_argument("--checkpoint", default="", help="resumable trainer state (written every --checkpoint-every)")
    p.add_argument("--checkpoint-every", type=int, default=500)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--stop-at", type=int, default=0,
                   help="end this call after that step (checkpointed; --resume continues the same schedule)")
    p.add_argument("--save", default="", help="write the trained policy here (as imanip train's policy.pt)")
    p.add_argument("--out", default="", help="also write the summary JSON to this file")
    args = p.parse_args(argv)
    if args.contrast_samples < 0:
        raise SystemExit(f"learning.py: --contrast-samples must be >= 0 (0: every sample), got {args.contrast_samples}")
    if args.contrast_samples and not args.instruction_contrast:
        raise SystemExit("learning.py: --contrast-samples sets how many samples the instruction contrast takes: "
                         "give --instruction-contrast WEIGHT too")
    if args.raw_episodes and args.ema is None:
        raise SystemExit("learning.py: --raw-episodes compares the raw weights with the average: give --ema too")

    import torch

    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    from imanip.training.checkpoint import save_policy
    from imanip.models.factory import make_policy
    from imanip.training.stage import build_stage
    from imanip.training.trainer import TrainConfig

    train_options, overrides = tree_overrides(args.overrides)
    try:
        cfg = TrainConfig(
            steps=args.steps, batch_size=args.batch_size, lr=args.lr, weight_decay=args.weight_decay,
            optimizer=args.optimizer, warmup_steps=args.warmup, schedule=args.schedule, grad_clip=args.grad_clip or None,
            augment=not args.no_augment, max_yaw_deg=args.max_yaw_deg, translation_fraction=args.translation_fraction,
            seed=args.seed, progress=False, checkpoint_every=args.checkpoint_every if args.checkpoint else 0,
            ema_decay=args.ema,
            mirror=args.mirror, colour_swap=args.colour_swap, trans_sigma=args.trans_sigma, rot_sigma=args.rot_sigma, **train_options,
        )
        from imanip.models.factory import SIZES

        SIZES[args.config](**overrides).validate()  # the policy's settings, before any demo is recorded
    except (TypeError, ValueError) as exc:
        raise SystemExit(f"learning.py: {exc}") from None
    try:
        train_sets, held_sets = load_sets(args)
    except (FileNotFoundError, ValueError) as exc:  # DataFileError is a ValueError
        raise SystemExit(f"learning.py: {exc}") from None
    bounds = train_sets[0].meta["bounds"]
    module = make_policy(args.config, bounds, args.seed, datasets=train_sets, **overrides)
    extra = []
    if args.instruction_contrast:
        from imanip.objectives.instruction_contrast import InstructionContrastLoss, dataset_alternatives

        try:
            extra.append(InstructionContrastLoss(
                module, dataset_alternatives(train_sets), weight=args.instruction_contrast, trans_sigma=args.trans_sigma,
                samples=args.contrast_samples or None, seed=args.seed + 4))
        except ValueError as err:
            raise SystemExit(f"learning.py: --instruction-contrast: {err}") from None
    eval_at = sorted({int(s) for s in args.eval_at.split(",") if s.strip()} | {args.steps})
    watch = Watch(module, args, train_sets, held_sets, eval_at)
    trainer = build_stage(
        module, train_sets, cfg, balance=args.balance, keyframe_share=args.keyframe_share,
        arrival_radius=args.arrival_radius, extra_losses=lambda: extra,
        checkpoint=args.checkpoint or None, callbacks=[watch],
    )
    watch.trainer = trainer
    if args.checkpoint and Path(args.checkpoint).is_file():
        if not args.resume:
            raise SystemExit(f"learning.py: {args.checkpoint} exists: pass --resume to continue it")
        trainer.try_resume()
        print(json.dumps({"resumed_at": trainer.step}), flush=True)
    print(json.dumps(dict(
        skills=[d.skill for d in train_sets], train_samples=sum(len(d) for d in train_sets),
        heldout_samples=sum(len(d) for d in held_sets), params=sum(p.numel() for p in module.parameters()),
        threads=torch.get_num_threads(), config=dataclasses.asdict(module.policy.config), train=dataclasses.asdict(cfg),
    )), flush=True)
    if args.stop_at and trainer.step >= args.stop_at:
        print(json.dumps({"stopped_at": trainer.step, "evals": watch.evals}), flush=True)
        return 0
    watch.begin()
    # the average replaces the weights at the stage's end: the raw ones are kept for --raw-episodes
    watch.keep_raw = bool(args.raw_episodes)
    trainer.fit(resume=False, stop_after=(args.stop_at - trainer.step) if args.stop_at else None)
    if trainer.step < cfg.steps:  # --stop-at
        if args.checkpoint:
            trainer.save()
        print(json.dumps({"stopped_at": trainer.step, "evals": watch.evals}), flush=True)
        return 0
    curve, evals, train_s = watch.curve, watch.evals, watch.train_s
    skills = [d.skill for d in train_sets]
    summary = {k: v for k, v in evals[-1].items() if k not in ("step", "train_s")}

    def closed_loop(episodes):
        from imanip.evaluation import evaluate_skills

        module.eval()
        results = evaluate_skills(module, skills, episodes, max_keyframes=args.max_keyframes,
                                  workers=args.eval_workers or os.cpu_count() or 1, candidates=args.candidates)
        seconds = results.pop("_seconds")
        detail = dict(
            {s: {k: r[k] for k in ("successes", "episodes", "failures", "keyframes_mean", "seconds_per_episode",
                 "per_episode", "per_episode_reason", "per_episode_variation", "by_variation", "fallbacks") if k in r}
             for s, r in results.items()}, seconds=seconds)
        return {s: r["success"] for s, r in results.items()}, detail

    if trainer.average is not None and args.raw_episodes:
        raw = summary.setdefault("raw", {})
        with watch.raw_weights():
            raw["closed_loop"], raw["closed_loop_detail"] = closed_loop(args.raw_episodes)
    if args.save:
        from imanip.files import sha256

        save_policy(module, args.save, skills=skills, bounds=bounds)
        # The results file names the policy it measured, so a shared base can be checked.
        summary.update(policy=str(args.save), policy_sha256=sha256(args.save))
    if args.episodes:
        summary["closed_loop"], summary["closed_loop_detail"] = closed_loop(args.episodes)
    summary.update(
        steps=cfg.steps, train_seconds=round(train_s, 1), steps_per_s=round(cfg.steps / max(train_s, 1e-9), 3),
        command="python benchmarks/learning.py " + " ".join(sys.argv[1:] if argv is None else argv),
        curve=curve, evals=evals,
    )
    line = json.dumps(summary)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(line + "\n")
    print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

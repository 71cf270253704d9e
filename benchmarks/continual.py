"""Does the incremental stage learn the new skill and keep the old ones? Print its curves.

    python benchmarks/continual.py --base docs/results/policies/b2_base.pt --new slide_block \\
        --method imanip --steps 800 --eval-at 0,200,400 --heldout-demos 5 --episodes 25

From a trained base policy (``imanip train``'s or ``learning.py --save``'s ``policy.pt``, no
prompts yet), it runs the real continual learner (:class:`~imanip.continual.ContinualLearner`)
on ``B<n>-1N<m>``: a base stage of 0 steps (the method grows, replay fills its memory from the
base policy), then one incremental stage on the ``--new`` skills with the method (a preset,
changed by ``--set option=value``), probed by :class:`~imanip.continual.probe.StageProbe`.
One JSON object per line:

* ``{"curve": ...}`` every ``--log-every`` steps: loss per term, gradient norm, the share of
  batch rows from the old skills (``replay_share``);
* ``{"eval": ...}`` at each ``--eval-at`` step and at the end: per skill, old and new, the
  offline match on ``heldout_keyframes`` (keyframe observations of ``--heldout-demos`` demos
  from unseen seeds) and ``train_keyframes`` (the training demos' keyframe observations);
  ``drift``: each parameter group's relative L2 distance from the base; ``buffers_changed``;
* last, the summary: closed-loop success per stage (``--episodes`` per skill on the
  evaluation's seeds; the base's is computed once per base file and episode count and kept
  beside it as ``<base>.eval<N>.json``; an old skill whose outputs are bit-identical to the
  base's, by :func:`~imanip.evaluation.cache.outputs_fingerprint`, keeps the base's episodes
  instead of replaying them), Old/New/All, forgetting, trainable parameters,
  wall times, the hardware and the command. ``--out FILE`` also writes it, as a results file
  with the curve and the evaluations inside.

The old skills are the base file's (``skills`` in its sidecar) unless ``--old`` says. Demos
come from ``--data-dir`` (the experiments' cache, recorded there once).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from learning import parse_value  # noqa: E402

from imanip.hardware import hardware  # noqa: E402


#: the TrainConfig fields this script's flags set (``--set train.NAME`` refuses them, naming the flag)
TRAIN_FLAGS = {
    "steps": "--steps", "batch_size": "--batch-size", "lr": "--lr", "warmup_steps": "--warmup",
    "schedule": "--schedule", "augment": "--augment", "colour_swap": "--colour-swap", "seed": "--seed",
    "progress": "(its JSON lines)",
}


def train_options(pairs) -> dict:
    """``--set train.NAME=V`` pairs -> TrainConfig options, typed by their fields (the
    configuration tree's reading: ``train.ema_decay=0.999``, ``train.rot_sigma=1``)."""
    from imanip.config_tree import stage_options

    try:
        return stage_options(pairs, {"train": TRAIN_FLAGS, "policy": {}}, "continual.py")[0]
    except ValueError as exc:
        raise SystemExit(str(exc)) from None


def method_options(pairs) -> dict:
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise SystemExit(f"continual.py: --set expects option=value, got {pair!r}")
        value = value.strip()
        # "freeze=encoder,decoder": a tuple of groups; anything else as learning.py reads it
        out[key.strip()] = tuple(v.strip() for v in value.split(",") if v.strip()) if "," in value else parse_value(value)
    return out


DETAIL_KEYS = ("successes", "episodes", "failures", "per_episode", "by_variation")


def closed_loop_detail(res: dict) -> dict:
    """Per skill, what evaluate_skills reports beside the rate (its ``_seconds`` left out)."""
    return {s: {k: r[k] for k in DETAIL_KEYS if k in r} for s, r in res.items() if not s.startswith("_")}


def base_success(base: Path, skills, episodes: int, max_keyframes: int, workers: int, module, log) -> dict:
    """The base policy's closed loop on its skills, computed once per base file and episode count."""
    import hashlib
    import json

    from imanip.evaluation import evaluate_skills
    from imanip.evaluation.cache import key_fields, runtime_fields
    from imanip.files import atomic_write_json, read_json, sha256

    digest = sha256(base)
    # the evaluation's whole key (code digest, executor, runtime, versions), as EvalCache keys it:
    # a file of other evaluation code is another file, never read for this one
    key = {s: key_fields(f"sha256:{digest}", s, episodes, max_keyframes=max_keyframes, runtime=runtime_fields(module))
           for s in skills}
    tag = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]
    cache = base.with_name(f"{base.name}.eval{episodes}.{tag}.json")
    if cache.is_file():
        doc = read_json(cache, "base evaluation")
        if doc.get("sha256") == digest and doc.get("key") == key and all(s in doc["success"] for s in skills):
            log(f"base closed loop from {cache}")
            return doc
    log(f"base closed loop: {episodes} episodes x {list(skills)}")
    res = evaluate_skills(module, list(skills), episodes, max_keyframes=max_keyframes, workers=workers)
    seconds = res.pop("_seconds", None)
    doc = dict(sha256=digest, key=key, episodes=episodes, seconds=seconds,
               success={s: r["success"] for s, r in res.items()}, detail=closed_loop_detail(res))
    atomic_write_json(cache, doc)
    return doc


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--base", required=True, help="the trained base policy file (no prompts)")
    p.add_argument("--old", default="", help="comma-separated old skills (default: the base file's skills)")
    p.add_argument("--new", required=True, help="comma-separated new skills of the incremental stage")
    p.add_argument("--method", default="imanip", help="a method preset (imanip, finetune, joint, er, tib, ...)")
    p.add_argument("--set", dest="options", action="append", default=[], metavar="OPTION=VALUE",
                   help="a method option (Method.configure: selector, per_keyframe, distill_weight, freeze, ...), "
                        "or train.NAME=VALUE for a TrainConfig field its flags leave (train.ema_decay=0.999, "
                        "train.rot_sigma=1)")
    p.add_argument("--resimulate-unchanged", action="store_true",
                   help="simulate old skills whose outputs are bit-identical to the base's too")
    p.add_argument("--data-dir", default="runs/data")
    p.add_argument("--demos", type=int, default=20, help="training demos per skill")
    p.add_argument("--new-demos", type=int, default=0, help="training demos of each new skill (0: --demos)")
    p.add_argument("--new-variations-per-scene", type=int, default=1, metavar="K",
                   help="record each scene of a new skill in K of its variations (K scenes fewer, same demo count)")
    p.add_argument("--heldout-demos", type=int, default=5, help="demos per skill from unseen seeds (0: none)")
    p.add_argument("--heldout-seed", type=int, default=5000)
    p.add_argument("--steps", type=int, default=800)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--schedule", default="cosine", choices=("cosine", "constant"))
    p.add_argument("--augment", action="store_true", help="SE(3) augmentation (off, as the cpu budgets)")
    p.add_argument("--colour-swap", type=float, default=0.0,
                   help="trade the named colour with another one in the scene, image and words, in this share "
                        "of the samples whose instruction names a colour (imanip.transforms.colour_swap)")
    p.add_argument("--keyframe-share", type=float, default=0.5)
    p.add_argument("--arrival-radius", type=float, default=0.03)
    p.add_argument("--eval-at", default="0", help="comma-separated steps of the offline match (the last always)")
    p.add_argument("--eval-samples", type=int, default=0, help="at most this many keyframe observations per skill (0: all)")
    p.add_argument("--log-every", type=int, default=50)
    p.add_argument("--episodes", type=int, default=0, help="closed-loop episodes per skill after the stage (0: none)")
    p.add_argument("--max-keyframes", type=int, default=25)
    p.add_argument("--workers", type=int, default=0, help="recording and closed-loop worker processes (0: one per core)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: all cores)")
    p.add_argument("--run-dir", default="", help="the learner's run folder (default: runs/continual/<method>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --run-dir")
    p.add_argument("--save", default="", help="write the policy after the stage here")
    p.add_argument("--out", default="", help="also write the summary JSON to this file")
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    from imanip.continual import ContinualLearner, LearnerConfig, Scenario
    from imanip.continual.methods import preset
    from imanip.continual.metrics import compute_metrics
    from imanip.continual.probe import StageProbe, probe_sets
    from imanip.evaluation import evaluate_skills
    from imanip.evaluation.cache import outputs_fingerprint
    from imanip.data.demo_cache import prepare_datasets
    from imanip.registry import skills as registered
    from imanip.training.checkpoint import load_policy, save_policy
    from imanip.training.trainer import TrainConfig

    def log(msg):
        print(f"[continual] {msg}", file=sys.stderr, flush=True)

    wall0 = time.perf_counter()
    base = Path(args.base)
    if not base.is_file():
        raise SystemExit(f"continual.py: --base {base}: no such file")
    base_module, ckpt = load_policy(base)
    old = [s.strip() for s in args.old.split(",") if s.strip()] or list(ckpt.get("skills") or [])
    new = [s.strip() for s in args.new.split(",") if s.strip()]
    if not old:
        raise SystemExit(f"continual.py: {base} names no skills: give --old")
    if set(old) & set(new):
        raise SystemExit(f"continual.py: skills {sorted(set(old) & set(new))} are both old and new")
    order = old + new
    registered().check(order)
    scenario = Scenario.parse(f"B{len(old)}-1N{len(new)}", order, known=registered().classes)
    try:
        trained = [o for o in args.options if o.partition("=")[0].strip().startswith("train.")]
        method = preset(args.method).configure(**method_options([o for o in args.options if o not in trained]))
        train_extra = train_options(trained)
    except ValueError as err:
        raise SystemExit(f"continual.py: {err}") from None

    try:  # every setting is checked before a demo is recorded
        train = TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, warmup_steps=args.warmup,
                            schedule=args.schedule, augment=args.augment, colour_swap=args.colour_swap,
                            seed=args.seed, progress=False, **train_extra)
        lcfg = LearnerConfig(train=train, base_steps=0, base_policy=str(base), seed=args.seed,
                             keyframe_share=args.keyframe_share or None, arrival_radius=args.arrival_radius or None)
    except ValueError as err:
        raise SystemExit(f"continual.py: {err}") from None
    if args.new_demos < 0 or args.demos < 1:
        raise SystemExit(f"continual.py: --demos must be >= 1 and --new-demos >= 0, got {args.demos}, {args.new_demos}")
    workers = args.workers or os.cpu_count() or 1
    datasets = prepare_datasets(old, args.demos, args.data_dir, workers=workers)
    if args.new_variations_per_scene < 1:
        raise SystemExit(f"continual.py: --new-variations-per-scene must be >= 1, got {args.new_variations_per_scene}")
    datasets.update(prepare_datasets(new, args.new_demos or args.demos, args.data_dir, workers=workers,
                                     variations_per_scene=args.new_variations_per_scene))
    held = prepare_datasets(order, args.heldout_demos, args.data_dir, seed=args.heldout_seed, workers=workers) \
        if args.heldout_demos else None
    sets = probe_sets(datasets, held, args.eval_samples, args.seed)

    eval_at = tuple(sorted({int(s) for s in args.eval_at.split(",") if s.strip()}))
    probe = StageProbe(at=eval_at, log_every=args.log_every).watch(sets, emit=lambda row: print(json.dumps(row), flush=True))
    closed, base_prints = {}, {}

    def evaluate(module, skills, stage=None):
        if not args.episodes:
            return {s: 0.0 for s in skills}
        if stage == 0:
            doc = base_success(base, skills, args.episodes, args.max_keyframes, workers, module, log)
            closed[0] = doc
            base_prints.update({s: outputs_fingerprint(module, s) for s in skills})
            return {s: doc["success"][s] for s in skills}
        # An old skill whose outputs did not change (the same fingerprint as the grown base's,
        # imanip.evaluation.cache) plays the base's episodes again: its seeds and planning are
        # fixed, so it is not simulated twice unless --resimulate-unchanged says.
        same = [] if args.resimulate_unchanged else [
            s for s in skills if s in base_prints and outputs_fingerprint(module, s) == base_prints[s]]
        todo = [s for s in skills if s not in same]
        if same:
            log(f"outputs unchanged since the base for {same}: their base episodes stand")
        t0 = time.perf_counter()
        res = evaluate_skills(module, todo, args.episodes, max_keyframes=args.max_keyframes, workers=workers) if todo else {}
        res.pop("_seconds", None)
        success = {s: closed[0]["success"][s] for s in same} | {s: r["success"] for s, r in res.items()}
        closed[stage] = dict(seconds=round(time.perf_counter() - t0, 1), success=success,
                             detail=closed_loop_detail(res), unchanged_from_base=same)
        return {s: success[s] for s in skills}

    run_dir = Path(args.run_dir or f"runs/continual/{method.name}")
    if run_dir.exists() and not args.resume:
        log(f"removing the previous run in {run_dir} (--resume continues it instead)")
        shutil.rmtree(run_dir)
    print(json.dumps(dict(base=str(base), old=old, new=new, scenario=scenario.spec, method=method.spec(),
                          train_samples={s: len(d) for s, d in datasets.items()},
                          probe_samples={n: {s: len(d) for s, d in per.items()} for n, per in sets.items()},
                          hardware=hardware())), flush=True)
    learner = ContinualLearner(scenario, method, datasets, evaluate, run_dir, lcfg, log=log, observers=[probe])
    doc = learner.run(resume=args.resume)
    if args.save:
        save_policy(learner.module, args.save, skills=order, bounds=list(datasets[order[0]].meta["bounds"]))
    probe_rows = probe.rows
    stages = doc["stages"]
    summary = dict(
        scenario=scenario.spec, method=method.spec(), base=str(base), old=old, new=new,
        closed_loop={t: st["success"] for t, st in enumerate(stages)} if args.episodes else None,
        closed_loop_detail=closed or None,
        metrics=compute_metrics(stages) if args.episodes else None,
        train_options=train_extra,
        trainable_params=stages[-1]["trainable_params"], total_params=stages[-1]["total_params"],
        memory=stages[-1].get("memory"), steps=args.steps, stage_seconds=stages[-1]["seconds"],
        wall_seconds=round(time.perf_counter() - wall0, 1), hardware=hardware(),
        command="python benchmarks/continual.py " + " ".join(sys.argv[1:] if argv is None else argv),
        curve=[r["curve"] for r in probe_rows if "curve" in r], evals=[r["eval"] for r in probe_rows if "eval" in r],
    )
    line = json.dumps(summary)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(summary, indent=1) + "\n")
    print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Does the incremental stage learn the new skill and keep the old ones? One step from a base file.

    python benchmarks/continual.py --base docs/results/policies/base5.pt --new slide_block \\
        --method adapters --seed 0 --steps 800 --probe-at 0,200,400 --probe-heldout-demos 5 --episodes 25

A client of ``imanip run recipes/new_skill.py`` (:mod:`imanip.new_skills`): the same
experiment, the same run folder (``--run-dir``/``<method>_seed<k>``, resumable with
``--resume``), the same evaluation cache and probe. Every other flag is an experiment key
(``--steps 800`` is ``--set steps=800``, ``--train.ema-decay 0.999`` is
``--set train.ema_decay=0.999``; ``imanip run recipes/new_skill.py --print-config`` lists
them). Prints the run's results as one JSON line (``--out FILE`` also writes it) with the
probe's ``curve`` and ``evals`` and the ``old``/``new`` skills beside them.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

RECIPE = Path(__file__).resolve().parent.parent / "recipes" / "new_skill.py"

#: this script's flags from before they were the experiment's keys: published commands keep running
LEGACY_FLAGS = {"--eval-at": "--probe-at", "--heldout-demos": "--probe-heldout-demos",
                "--heldout-seed": "--probe-heldout-seed", "--eval-samples": "--probe-samples",
                "--log-every": "--probe-log-every", "--warmup": "--warmup-steps", "--schedule": "--train.schedule",
                "--colour-swap": "--train.colour-swap"}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--base", required=True, help="the trained base policy file (its sidecar names the old skills)")
    p.add_argument("--new", required=True, help="comma-separated new skills of the incremental stage")
    p.add_argument("--old", default="", help="comma-separated old skills (default: the base file's)")
    p.add_argument("--method", default="imanip", help="a method preset (imanip, finetune, adapters, ...)")
    p.add_argument("--seed", type=int, default=0, help="the training seed")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="an experiment key, as imanip run --set takes it")
    p.add_argument("--run-dir", default="", help="the experiment folder (default: runs/continual/<method>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --run-dir")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's own choice)")
    p.add_argument("--save", default="", help="copy the policy after the stage here")
    p.add_argument("--out", default="", help="also write the results JSON to this file")
    args, rest = p.parse_known_args(argv)

    from imanip.files import atomic_write_json
    from imanip.recipes import flag_pairs, load_recipe, resolve_config

    rest = [LEGACY_FLAGS.get(flag, flag) + eq + value for flag, eq, value in (a.partition("=") for a in rest)]
    if not Path(args.base).is_file():
        raise SystemExit(f"continual.py: --base {args.base}: no such file")
    try:
        recipe = load_recipe(RECIPE)
        sets = [f"base_policy={args.base}", f"new={args.new}", f"old={args.old}", f"methods={args.method}",
                f"seeds={args.seed}"] + flag_pairs(rest, "continual.py") + args.sets
        cfg = resolve_config(recipe, sets)
        if args.threads:
            import torch

            torch.set_num_threads(args.threads)
        out = Path(args.run_dir or f"runs/continual/{args.method}")
        doc = recipe.main(cfg, out, args.resume)[0]
    except (ValueError, FileNotFoundError, FileExistsError, KeyError) as exc:
        raise SystemExit(f"continual.py: {exc}") from None
    run = out / f"{doc['method']}_seed{args.seed}"
    probe = doc.get("probe", {})
    summary = dict(doc, old=doc["config"]["old"], new=doc["config"]["new"], base=args.base, run=str(run),
                   curve=probe.get("curve", []), evals=probe.get("evals", []))
    if args.save:
        last = run / "policies" / f"stage_{len(doc['stages']) - 1}.pt"
        Path(args.save).parent.mkdir(parents=True, exist_ok=True)
        for src, dst in ((last, Path(args.save)), (last.with_suffix(".json"), Path(args.save).with_suffix(".json"))):
            shutil.copyfile(src, dst)
    if args.out:
        atomic_write_json(args.out, summary)
    print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

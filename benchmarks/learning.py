"""Does the policy learn? ``imanip train`` with its learning report, under this script's older option names.

    python benchmarks/learning.py --skills turn_tap --demos 1 --steps 400 --no-augment
    python benchmarks/learning.py --skills turn_tap,open_drawer --steps 2000 \\
        --eval-at 500,1000,1500 --heldout-demos 5 --episodes 10

``imanip train --help`` explains the options (:mod:`imanip.training.learning_report`). This
script records ``--skills`` into the demo cache (``--record-demos``, ``--variations-per-scene``,
``--variation-order``, ``--recovery``), renames what changed name (:data:`RENAMED`; ``--ema D``
is ``--set train.ema_decay=D``), passes an option named after a TrainConfig field as ``--set
train.NAME`` (``--max-yaw-deg 45``) and ``--set KEY=V`` as ``--set policy.KEY=V``. ``--checkpoint
DIR/trainer.pt`` names the run folder (else a temporary one); ``--save`` gets a copy of its
policy. It prints imanip train's result, then the summary; DIR/learning.jsonl has each report.
"""

import argparse
import dataclasses
import json
import shutil
import sys
import tempfile
from pathlib import Path

from imanip.data.choices import VARIATION_ORDERS
from imanip.files import sidecar

RENAMED = {"--warmup": "--warmup-steps", "--eval-at": "--probe-at", "--eval-samples": "--probe-samples",
           "--config": "--policy", "--out": "--summary"}
#: this script's defaults where imanip train's differ (the report is always on)
DEFAULTS = {"--steps": "1000", "--log-every": "50"}


def _data_options(argv):
    """This script's own options (the demos it records) and the rest, for imanip train."""
    p = argparse.ArgumentParser(prog="learning.py", add_help=False)
    for flag, default in (("--skills", ""), ("--record-demos", 20), ("--variations-per-scene", 1), ("--recovery", 0),
                          ("--checkpoint", ""), ("--save", "")):
        p.add_argument(flag, type=type(default), default=default)
    p.add_argument("--variation-order", default="drawn", choices=VARIATION_ORDERS)
    return p.parse_known_args(argv)


def _recorded(args, data_dir: str) -> list[str]:
    from imanip.data.demo_cache import cache_folder, prepare_datasets
    from imanip.data.recovery import recovery_config

    skills = [s.strip() for s in args.skills.split(",") if s.strip()]
    if not skills:
        raise SystemExit(f"learning.py: --skills {args.skills!r} names no skill")
    options = dict(variations_per_scene=args.variations_per_scene, variation_order=args.variation_order,
                   recovery=recovery_config(args.recovery))
    prepare_datasets(skills, args.record_demos, data_dir, seed=0, **options)
    return [str(cache_folder(s, args.record_demos, data_dir, 0, **options)) for s in skills]


def _saved(doc: dict, out: Path, save: str, temporary: bool) -> dict:
    """The summary once the policy is copied to --save: it names the file the policy is kept in."""
    if save and Path(save).resolve() != (out / "policy.pt").resolve():
        Path(save).parent.mkdir(parents=True, exist_ok=True)
        for source, target in ((out / "policy.pt", Path(save)), (sidecar(out / "policy.pt"), sidecar(save))):
            shutil.copyfile(source, target)
        doc["policy"] = str(save)  # the same bytes: policy_sha256 holds
    elif temporary:  # nothing keeps the policy it names
        doc = {k: v for k, v in doc.items() if k not in ("policy", "policy_sha256")}
    return doc


def translated(rest: list[str]) -> list[str]:
    """This script's remaining options in imanip train's names."""
    from imanip.cli import build_parser
    from imanip.training.trainer import TrainConfig

    # imanip train's own options pass as they are (argparse keeps no public list of them)
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    known, fields = set(sub.choices["train"]._option_string_actions), {f.name for f in dataclasses.fields(TrainConfig)}
    out, tokens = [], iter(rest)
    for token in tokens:
        flag, eq, inline = token.partition("=") if token.startswith("--") else (token, "", "")
        flag, name = RENAMED.get(flag, flag), "ema_decay" if flag == "--ema" else flag[2:].replace("-", "_")
        if flag == "--set" or (flag not in known and name in fields):
            value = inline if eq else next(tokens, "")
            dotted = "." in value.partition("=")[0]
            out += ["--set", (value if dotted else f"policy.{value}") if flag == "--set" else f"train.{name}={value}"]
        else:
            out.append(flag + eq + inline)
    return out


def main(argv=None) -> int:
    from imanip.cli import main as imanip

    args, rest = _data_options(sys.argv[1:] if argv is None else list(argv))
    train = translated(rest)
    train += [x for flag, default in DEFAULTS.items() if flag not in train for x in (flag, default)]
    if args.skills:
        data_dir = train[train.index("--data-dir") + 1] if "--data-dir" in train else "runs/data"
        train += ["--data"] + _recorded(args, data_dir)
    if args.checkpoint and Path(args.checkpoint).name != "trainer.pt":
        raise SystemExit(f"learning.py: --checkpoint {args.checkpoint}: imanip train writes DIR/trainer.pt; name it so")
    temporary = not args.checkpoint
    out = Path(tempfile.mkdtemp(prefix="learning_")) if temporary else Path(args.checkpoint).parent
    summary = Path(train[train.index("--summary") + 1]) if "--summary" in train else out / "learning.json"
    try:
        rc = imanip(["train", "--out", str(out), *train])
        if rc == 0 and summary.is_file():
            doc = _saved(json.loads(summary.read_text()), out, args.save, temporary)
            summary.write_text(json.dumps(doc) + "\n")
            print(json.dumps(doc), flush=True)
        return rc
    finally:
        if temporary:
            shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())

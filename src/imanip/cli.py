"""The ``imanip`` command line.

Each subcommand imports what it needs when it runs, so that ``imanip --help`` and argument
errors answer at once instead of after torch, TorchRL and the simulator have loaded."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import textwrap
from pathlib import Path

from .data.choices import KEYFRAME_SOURCES, VARIATION_ORDERS


def _fail(command: str, exc: BaseException) -> int:
    """One line naming the command and the problem; exit 2 when the simulator cannot run, else 1."""
    from .doctor import SimulatorUnavailable

    # str(KeyError) quotes its message; other errors print as they are.
    message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
    print(f"imanip {command}: {message}", file=sys.stderr)
    return 2 if isinstance(exc, SimulatorUnavailable) else 1


def _count(minimum: int):
    """An argparse type: an integer >= ``minimum``, refused with the bound named."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    parse.__name__ = f"integer >= {minimum}"
    return parse


def _float_where(inside, requirement: str):
    """An argparse type: a float for which ``inside(value)`` holds (NaN fails every
    comparison, so it never passes), else an error saying ``requirement``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not inside(value):
            raise argparse.ArgumentTypeError(f"{requirement}, got {text}")
        return value

    return parse


_positive_float = _float_where(lambda v: 0 < v < float("inf"), "must be a positive finite number")
_nonnegative_float = _float_where(lambda v: 0 <= v < float("inf"), "must be a finite number >= 0")
_open_unit_float = _float_where(lambda v: 0 < v < 1, "must lie in (0, 1)")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("imanip")
    except PackageNotFoundError:  # a source tree on sys.path, not installed
        from . import __version__

        return __version__


class _HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Examples in epilogs keep their lines; every option's help ends with its default.

    A help text that already speaks of its default (``(default: all)``, what None means)
    is left as written, and so are flags and required options, which have no default to
    show."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text or action.required or action.nargs == 0 or action.default is argparse.SUPPRESS
                or not action.option_strings):
            return text
        return f"{text} (default: %(default)s)"


def _deprecated(new: str):
    """An argparse action for an old option name: it stores as ``new`` does and says so on stderr."""

    class Deprecated(argparse.Action):
        def __call__(self, parser, namespace, values, option_string=None):
            print(f"{parser.prog}: {option_string} is deprecated, use {new} (same meaning)", file=sys.stderr)
            setattr(namespace, self.dest, values)

    return Deprecated


def _one_skill(command: str, names: str | None) -> str | None:
    """``--skills`` of a command that writes one skill's dataset: one name, or an error naming them."""
    if names is None:
        return None
    listed = [n.strip() for n in names.split(",") if n.strip()]
    if len(listed) != 1:
        raise ValueError(f"--skills {names!r}: {command} writes one skill's dataset; give one name "
                         "and run it once per skill")
    return listed[0]


def _cmd_doctor(args) -> int:
    from .doctor import format_report, run_checks

    report = run_checks()
    if args.json:
        print(json.dumps(report.as_dict()))
    else:
        print(format_report(report))
    return 0 if report.ok else 1


def _cmd_smoke(args) -> int:
    from .doctor import SimulatorUnavailable
    from .smoke import run_smoke

    try:
        result = run_smoke(out=args.out, seed=args.seed, task=args.task)
    except SimulatorUnavailable as exc:
        return _fail("smoke", exc)
    print(json.dumps(result))
    return 0 if result["success"] else 1


def _cmd_skills(args) -> int:
    from .suite_info import describe_skills

    rows = describe_skills(measure_seeds=args.measure)
    if args.json:
        print(json.dumps(rows))
    else:
        print(f"{'skill':<18} {'variation':<16} {'n':>3}  {'horizon':<7} {'kf':>5}  instruction")
        for r in rows:
            print(
                f"{r['name']:<18} {r['variation_type']:<16} {r['variation_count']:>3}  "
                f"{r['horizon']:<7} {r['mean_keyframes'] if r['mean_keyframes'] is not None else '-':>5}  "
                f"{r['instruction_templates'][0]}"
            )
    return 0


def _cmd_record(args) -> int:
    from tqdm import tqdm

    from .data.dataset import KeyframeDataset
    from .data.recording import record_skill
    from .data.recovery import recovery_config
    from .doctor import SimulatorUnavailable

    skill = _one_skill("imanip record", args.skills)
    # Refuse what we must not write before spending minutes recording into it.
    if args.trajectory:
        _check_trajectory_target(args.trajectory, args.overwrite)
    KeyframeDataset.check_target(args.out, overwrite=args.overwrite)
    bar = tqdm(total=args.demos, desc=f"record {skill}", unit="demo", file=sys.stderr)

    def progress(ok, attempted):
        bar.n = ok
        bar.set_postfix(attempted=attempted)
        bar.refresh()

    try:
        samples, meta, stats = record_skill(
            skill, args.demos, seed=args.seed, augment_every=args.augment_every, progress=progress,
            keyframes=args.keyframes, workers=args.workers or os.cpu_count() or 1, trajectories=bool(args.trajectory),
            variations_per_scene=args.variations_per_scene, recovery=recovery_config(args.recovery),
            variation_order=args.variation_order,
        )
    except SimulatorUnavailable as exc:
        return _fail("record", exc)
    except (KeyError, ValueError, RuntimeError) as exc:
        return _fail("record", exc)
    finally:
        bar.close()
    KeyframeDataset(samples, meta).save(args.out, overwrite=args.overwrite)
    out = stats.summary()
    out.update(samples=len(samples), out=str(args.out), waypoint_agreement=meta["waypoint_agreement"])
    if args.trajectory:
        from .data.maniskill_format import write_trajectories

        out["trajectory"] = str(write_trajectories(args.trajectory, stats.trajectories, stats.env_info,
                                                   overwrite=args.overwrite))
    print(json.dumps(out))
    return 0


def _check_trajectory_target(path: str, overwrite: bool) -> None:
    target = Path(path)
    if target.suffix != ".h5":
        raise ValueError(f"--trajectory {path}: a ManiSkill trajectory file ends in .h5")
    for p in (target, target.with_suffix(".json")):
        if p.exists() and not overwrite:
            raise FileExistsError(f"{p} exists; pass --overwrite to replace it")


def _cmd_import(args) -> int:
    from tqdm import tqdm

    from .data.dataset import KeyframeDataset
    from .data.trajectory_import import trajectories_to_dataset

    skill = _one_skill("imanip import-trajectory", args.skills)
    KeyframeDataset.check_target(args.out, overwrite=args.overwrite)
    bar = tqdm(desc=f"import {Path(args.trajectory).name}", unit="demo", file=sys.stderr)

    def progress(done, total):
        bar.total = total
        bar.n = done
        bar.refresh()

    try:
        samples, meta = trajectories_to_dataset(args.trajectory, augment_every=args.augment_every,
                                                skill=skill, progress=progress)
    finally:
        bar.close()
    KeyframeDataset(samples, meta).save(args.out, overwrite=args.overwrite)
    print(json.dumps(dict(skill=meta["skill"], episodes=meta["episodes"], samples=len(samples),
                          keyframe_source=meta["keyframe_source"], out=str(args.out))))
    return 0


def _cmd_replay(args) -> int:
    from .data.dataset import KeyframeDataset
    from .doctor import SimulatorUnavailable
    from .evaluation.demo_replay import replay_dataset

    rows = []
    for path in args.data:
        try:
            result = replay_dataset(KeyframeDataset.load(path), episodes=args.episodes)
        except SimulatorUnavailable as exc:
            return _fail("replay", exc)
        except (FileNotFoundError, KeyError, ValueError) as exc:
            return _fail("replay", exc)
        rows.append(result)
        if not args.json:
            print(f"{result['skill']:<20} {sum(result['per_episode']):>3}/{result['episodes']:<3} "
                  f"failures: {result['failures'] or '-'}")
    if args.json:
        print(json.dumps(rows))
    return 0 if all(r["success"] == 1.0 for r in rows) else 3


def _cmd_train(args) -> int:
    from .cli_report import report_options
    from .training.single import train_policy

    if args.warmup_steps >= args.steps > 0:
        print(f"imanip train: warning: --warmup-steps {args.warmup_steps} >= --steps {args.steps}: the learning "
              "rate never leaves its warm-up ramp", file=sys.stderr)
    try:
        from .config_tree import stage_options

        flags = {"train": {"steps": "--steps", "batch_size": "--batch-size", "lr": "--lr", "augment": "--no-augment", "seed": "--seed",
                           "warmup_steps": "--warmup-steps", "grad_clip": "--grad-clip"},
                 "policy": {"size": "--policy"}}
        train_options, policy_options = stage_options(args.set or [], flags, "imanip train")
        result = train_policy(
            data=args.data, out=args.out, config=args.policy, steps=args.steps, batch_size=args.batch_size,
            lr=args.lr, seed=args.seed, resume=args.resume, augment=not args.no_augment,
            balance=args.balance, warmup_steps=args.warmup_steps, grad_clip=args.grad_clip,
            overwrite=args.overwrite, keyframe_share=args.keyframe_share, arrival_radius=args.arrival_radius,
            train_options=train_options, policy_options=policy_options, demos=args.demos,
            drop_recovery=args.drop_recovery, instruction_contrast=args.instruction_contrast,
            contrast_samples=args.contrast_samples, stop_at=args.stop_at, report=report_options(args),
            threads=args.threads,
        )
    except (FileNotFoundError, ValueError) as exc:
        return _fail("train", exc)
    print(json.dumps(result))
    return 0


def _cmd_eval(args) -> int:
    from tqdm import tqdm

    from .doctor import SimulatorUnavailable
    from .evaluation import EVAL_SEED_BASE, evaluate_skills
    from .training.checkpoint import load_policy

    same = _repeated_file(args.checkpoint)
    if same:
        # An ensemble of a policy with itself is that policy, evaluated at twice the cost.
        print(f"imanip eval: {same[0]} and {same[1]} are the same policy file; an ensemble needs different "
              "policies", file=sys.stderr)
        return 1
    if args.videos is not None and args.video is None:
        print("imanip eval: --videos is a setting of --video DIR, which is not given", file=sys.stderr)
        return 1
    try:
        loaded = [load_policy(path) for path in args.checkpoint]
        if len(loaded) == 1:
            module = loaded[0][0]
        else:
            from .evaluation.ensemble import PolicyEnsemble

            module = PolicyEnsemble([m for m, _ in loaded], names=args.checkpoint)
    except (FileNotFoundError, ValueError) as exc:
        return _fail("eval", exc)
    if args.plausibility is not None and args.guidance is None:
        print("imanip eval: --plausibility is a setting of --guidance, which is off", file=sys.stderr)
        return 1
    if args.skills is not None:
        skills = [s.strip() for s in args.skills.split(",") if s.strip()]
    else:
        named = [list(ckpt.get("skills", [])) for _, ckpt in loaded]
        if any(set(n) != set(named[0]) for n in named[1:]):
            listing = "; ".join(f"{p}: {','.join(n) or 'none'}" for p, n in zip(args.checkpoint, named))
            print(f"imanip eval: the checkpoints name different skills ({listing}): say which with --skills",
                  file=sys.stderr)
            return 1
        skills = named[0]
    if not skills and args.skills is not None:
        print(f"imanip eval: --skills {args.skills!r} names no skill", file=sys.stderr)
        return 1
    if not skills:
        print(f"imanip eval: no --skills given and the checkpoint{'s name' if len(loaded) > 1 else ' names'} none",
              file=sys.stderr)
        return 1
    if args.guidance is not None:
        from .evaluation.guidance import InstructionGuidance, skill_instructions

        try:
            module = InstructionGuidance(module, skill_instructions(skills), args.guidance,
                                         0.1 if args.plausibility is None else args.plausibility)
        except (KeyError, ValueError) as exc:
            return _fail("eval", exc)
    bar = tqdm(total=len(skills) * args.episodes, desc="eval", unit="ep", file=sys.stderr)

    def progress(skill, done, ok):
        bar.update(1)
        bar.set_postfix(skill=skill, ok=ok)

    try:
        results = evaluate_skills(
            module, skills, args.episodes, max_keyframes=args.max_keyframes, video_dir=args.video, progress=progress,
            workers=args.workers, videos=args.videos, candidates=args.candidates,
            seed_base=EVAL_SEED_BASE if args.seed_base is None else args.seed_base,
        )
    except SimulatorUnavailable as exc:
        return _fail("eval", exc)
    except KeyError as exc:
        return _fail("eval", exc)
    finally:
        bar.close()
    seconds = results.pop("_seconds", None)
    if args.json:
        print(json.dumps(dict(results, seconds=seconds)))
    else:
        fallbacks = args.candidates > 1
        print(f"{'skill':<18} {'success':>8} {'episodes':>9} {'s/episode':>10}" + (f" {'fallbacks':>9}" if fallbacks else "")
              + "  failures")
        for skill, r in results.items():
            print(f"{skill:<18} {r['success']:>8.2f} {r['episodes']:>9} {r['seconds_per_episode']:>10.2f}"
                  + (f" {r['fallbacks']:>9}" if fallbacks else "") + f"  {r['failures'] or '-'}"
                  + _by_variation(r["by_variation"]))
        mean = sum(r["success"] for r in results.values()) / len(results)
        print(f"{'mean':<18} {mean:>8.2f}   ({seconds} s in all; seeds {next(iter(results.values()))['seed_base']} on)")
    return 0


def _repeated_file(paths):
    """The first two of ``paths`` that are one file (as given), or None."""
    seen: dict = {}
    for path in paths:
        real = str(Path(path).resolve())
        if real in seen:
            return seen[real], path
        seen[real] = path
    return None


def _by_variation(counts, most: int = 4) -> str:
    """``"  by variation 7/13 4/12"`` for a skill with a few variations (a long list of
    1/1 and 0/1 reads as noise), else ""."""
    if not 1 < len(counts) <= most:
        return ""
    return "  by variation " + " ".join(f"{c['successes']}/{c['episodes']}" for c in counts)


def _cmd_run(args) -> int:
    from .distributed import init_from_env, is_main
    from .doctor import SimulatorUnavailable
    from .recipes import load_recipe, resolve_config

    try:
        recipe = load_recipe(args.recipe)
        flags = (["overwrite=true"] if args.overwrite else []) + (
            [f"stop_after_stage={args.stop_after_stage}"] if args.stop_after_stage is not None else []) + (
            [f"eval_cache={args.eval_cache}"] if args.eval_cache is not None else [])
        cfg = resolve_config(recipe, (args.set or []) + flags)
        if args.print_config:
            from .experiment_config import ExperimentConfig

            print(json.dumps(ExperimentConfig.from_dict(cfg).tree(), indent=1))
            return 0
    except (FileNotFoundError, ValueError) as exc:
        return _fail("run", exc)
    out = args.out or f"runs/{Path(args.recipe).stem}_{cfg.get('budget', 'cpu')}"
    # Under torchrun (WORLD_SIZE > 1) every rank joins the process group here.
    init_from_env()
    # With --json stdout carries the one JSON document; the tables a run prints go to stderr.
    tables = contextlib.redirect_stdout(sys.stderr) if args.json else contextlib.nullcontext()
    try:
        with tables:
            docs = recipe.main(cfg, out, args.resume)
    except SimulatorUnavailable as exc:
        return _fail("run", exc)
    except (KeyError, ValueError, FileNotFoundError) as exc:
        return _fail("run", exc)
    if args.json and is_main():
        print(json.dumps(docs, default=str))  # a recipe may return paths
    return 0


def _cmd_report(args) -> int:
    from .report.compare import compare_runs, comparison_table, load_run
    from .report.paired import paired_comparison, paired_table
    from .report.tables import markdown_report

    try:
        docs = [load_run(p) for p in args.runs]
    except (FileNotFoundError, ValueError) as exc:
        return _fail("report", exc)
    seen: dict = {}
    for given, doc in zip(args.runs, docs):
        real = str(Path(doc["path"]).resolve())
        if real in seen:
            # Counting one run twice would pass it off as two seeds.
            return _fail("report", ValueError(f"{given} and {seen[real]} are the same run ({real})"))
        seen[real] = given
    if len(docs) == 1:
        from .experiment import finish_run  # the plots need the experiment stack; comparisons do not

        if args.paired:
            print("imanip report: --paired needs two or more runs; reporting the one run", file=sys.stderr)
        doc = docs[0]
        if args.json:
            print(json.dumps({k: v for k, v in doc.items() if k != "path"}))
        else:
            print(markdown_report(doc))
        run_dir = Path(doc["path"]).parent
        if args.write:
            try:
                report = finish_run(doc, run_dir)
                print(f"imanip report: wrote {report} and {run_dir / 'plots'}/", file=sys.stderr)
            except OSError as exc:  # a read-only run folder still gets its report on stdout
                print(f"imanip report: could not write into {run_dir} ({exc.strerror})", file=sys.stderr)
        return 0
    table = compare_runs(docs)
    paired = None
    if args.paired:
        try:
            paired = paired_comparison(docs)
        except ValueError as exc:
            return _fail("report", exc)
    if args.json:
        print(json.dumps(table if paired is None else dict(table, paired=paired)))
    else:
        print(comparison_table(table))
        if paired is not None:
            print()
            print(paired_table(paired))
    return 0


def _command(sub, name: str, summary: str, description: str, example: str) -> argparse.ArgumentParser:
    """A subcommand under the one convention: a summary for ``imanip --help``, a description
    and an example for its own ``--help``, every option's default shown."""
    text = textwrap.fill(f"{summary[0].upper()}{summary[1:]}. {description}", 79)
    return sub.add_parser(name, help=summary, description=text, epilog=f"example:\n  {example}",
                          formatter_class=_HelpFormatter)


def _resume_or_overwrite(p, resume_help: str, overwrite_help: str) -> None:
    # Continuing an earlier run and deleting it are opposites: asking for both is a mistake.
    group = p.add_mutually_exclusive_group()
    group.add_argument("--resume", action="store_true", help=resume_help)
    group.add_argument("--overwrite", action="store_true", help=overwrite_help)


def _skills_option(p, required: bool, help: str, default_help: str = "") -> None:
    """``--skills`` as every command spells it, with ``--skill`` kept as a deprecated alias."""
    group = p.add_mutually_exclusive_group(required=required)
    # A required option has no default to show (SUPPRESS), an optional one says what None means.
    group.add_argument("--skills", default=argparse.SUPPRESS if required else None, metavar="NAME",
                       help=help + default_help)
    # Hidden from --help, which teaches one spelling; using it prints the note.
    group.add_argument("--skill", dest="skills", action=_deprecated("--skills"), metavar="NAME",
                       default=argparse.SUPPRESS, help=argparse.SUPPRESS)


def _json_option(p, what: str = "print the result as one JSON object") -> None:
    p.add_argument("--json", action="store_true", help=what)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="imanip", description="Skill-incremental learning for robotic manipulation on ManiSkill3.",
        epilog="example:\n  imanip doctor\n  imanip run recipes/quickstart.py --set budget=smoke\n\n"
               "`imanip COMMAND --help` describes each command.",
        formatter_class=_HelpFormatter)
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}",
                        help="print the package version and exit")
    parser.add_argument("--verbose", action="store_true", help="show the libraries' INFO logging")
    parser.add_argument("--suite-package", default=None, metavar="PKG",
                        help="the skill suite package (default: imanip_envs, loaded when first needed)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = _command(sub, "doctor", "check versions, the Vulkan render device and CUDA",
                 "Exits 1 when a check fails.", "imanip doctor --json")
    _json_option(p)
    p.set_defaults(func=_cmd_doctor)

    p = _command(sub, "smoke", "a rendered scripted rollout on PickCube-v1",
                 "Prints one JSON object; exits 1 when the cube is not picked.", "imanip smoke --out runs/smoke")
    p.add_argument("--task", default="PickCube-v1", help="the ManiSkill task (only PickCube-v1 has a script)")
    p.add_argument("--seed", type=_count(0), default=0, help="the episode's seed")
    p.add_argument("--out", default=None, help="folder for the rendered frames, one PNG strip (default: none written)")
    _json_option(p, "print one JSON object (the output is one either way)")
    p.set_defaults(func=_cmd_smoke)

    p = _command(sub, "skills", "list the skill suite",
                 "One row per skill: variations, horizon, mean keyframes, an instruction.",
                 "imanip skills --measure 3")
    _json_option(p, "print a JSON list")
    p.add_argument(
        "--measure", type=_count(0), default=0, metavar="SEEDS",
        help="run SEEDS expert episodes per skill to measure its mean keyframes, the kf column (default 0: skip)",
    )
    p.set_defaults(func=_cmd_skills)

    p = _command(sub, "record", "record expert demonstrations of a skill as keyframe samples",
                 "The scripted expert attempts seeds from --seed on until --demos succeed; prints one JSON object.",
                 "imanip record --skills open_drawer --demos 20 --out runs/data/open_drawer --workers 2")
    _skills_option(p, True, "the skill to record, one name (see `imanip skills`)")
    demos = p.add_mutually_exclusive_group(required=True)
    demos.add_argument("--demos", type=_count(1), default=argparse.SUPPRESS, metavar="N",
                       help="successful demos to keep")
    demos.add_argument("--episodes", dest="demos", type=_count(1), action=_deprecated("--demos"), metavar="N",
                       default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    p.add_argument("--out", required=True, help="dataset folder to write (empty or new)")
    p.add_argument("--overwrite", action="store_true", help="replace the dataset already in --out")
    p.add_argument("--seed", type=_count(0), default=0, help="first seed; later attempts use the next seeds")
    p.add_argument("--augment-every", type=_count(0), default=10, help="demo-augmentation stride in frames (0: off)")
    p.add_argument("--keyframes", choices=KEYFRAME_SOURCES, default="waypoints",
                   help="keyframe labels: the expert's commanded waypoints, or PerAct's discovery on the dense trajectory")
    p.add_argument("--workers", type=_count(1), default=None,
                   help="processes attempting seeds side by side; the demos are the same for any number "
                        "(default: by core count)")
    p.add_argument("--variations-per-scene", type=_count(1), default=1,
                   help="record each scene in this many variations (the seed's own and the next ones)")
    p.add_argument("--recovery", type=_count(0), default=0, metavar="N",
                   help="also store N recovery states per keyframe: the tool 3-6 cm off the keyframe, labelled "
                        "with it (DART-style; 0: none)")
    p.add_argument("--variation-order", choices=VARIATION_ORDERS, default="drawn",
                   help="each scene's variation: the one its seed draws, or seed %% count (every variation named)")
    p.add_argument("--trajectory", default=None, metavar="FILE.h5",
                   help="also write the demos in ManiSkill's trajectory format (FILE.h5 + FILE.json; default: none written)")
    _json_option(p, "print one JSON object (the output is one either way)")
    p.set_defaults(func=_cmd_record)

    p = _command(sub, "import-trajectory",
                 "a keyframe dataset from a ManiSkill trajectory file (.h5 + .json with env states)",
                 "Replays each episode's env states to label its keyframes; prints one JSON object.",
                 "imanip import-trajectory demos/turn_tap.h5 --out runs/data/turn_tap")
    p.add_argument("trajectory", help="FILE.h5 (FILE.json beside it)")
    p.add_argument("--out", required=True, help="dataset folder to write (empty or new)")
    p.add_argument("--overwrite", action="store_true", help="replace the dataset already in --out")
    _skills_option(p, False, "the suite skill the file shows, one name", " (default: found from the file's env_id)")
    p.add_argument("--augment-every", type=_count(0), default=10, help="demo-augmentation stride in frames (0: off)")
    _json_option(p, "print one JSON object (the output is one either way)")
    p.set_defaults(func=_cmd_import)

    p = _command(sub, "replay", "execute datasets' keyframe labels open loop on their own seeds (a data check)",
                 "Exits 3 when an episode's labels do not solve it again.",
                 "imanip replay runs/data/open_drawer runs/data/turn_tap --episodes 5")
    p.add_argument("data", nargs="+", help="dataset folders written by `imanip record`")
    p.add_argument("--episodes", type=_count(1), default=None, metavar="N",
                   help="replay only each dataset's first N episodes (default: every one)")
    _json_option(p, "print a JSON list, one object per dataset")
    p.set_defaults(func=_cmd_replay)

    p = _command(sub, "train", "train the voxel policy on recorded datasets (multi-task, one stage)",
                 "Writes OUT/policy.pt (with its sidecar policy.json), OUT/trainer.pt and OUT/logs; with a "
                 "learning-report option also OUT/learning.jsonl (curve and probe as they come) and the summary "
                 "(--summary, OUT/learning.json); prints one JSON object.",
                 "imanip train --data runs/data/open_drawer runs/data/turn_tap --out runs/base --steps 3000 "
                 "--probe-at 1000,2000 --heldout-demos 5 --episodes 10")
    p.add_argument("--data", nargs="+", required=True, help="dataset folders written by `imanip record`")
    p.add_argument("--out", required=True, help="run folder (policy.pt, trainer.pt, logs)")
    size = p.add_mutually_exclusive_group()
    # "policy" as the experiment's key names the model size; --config was this command's old name.
    size.add_argument("--policy", choices=["cpu", "paper"], default="cpu", help="the policy's size")
    size.add_argument("--config", dest="policy", choices=["cpu", "paper"], action=_deprecated("--policy"),
                      default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    p.add_argument("--steps", type=_count(0), default=3000, help="optimiser steps")
    p.add_argument("--batch-size", type=_count(1), default=4, help="samples per step")
    p.add_argument("--lr", type=_positive_float, default=1e-3, help="peak learning rate")
    p.add_argument("--seed", type=_count(0), default=0, help="seed of the weights and the batches")
    p.add_argument("--no-augment", action="store_true", help="train without SE(3) augmentation")
    p.add_argument("--balance", choices=["keyframe", "uniform"], default="keyframe",
                   help="batches: every skill and keyframe index equally often, or every stored sample")
    p.add_argument("--warmup-steps", type=_count(0), default=100, help="steps of the learning rate's linear warm-up")
    p.add_argument("--grad-clip", type=_nonnegative_float, default=1.0, help="clip the gradient norm to this (0: off)")
    p.add_argument("--keyframe-share", type=_open_unit_float, default=None,
                   help="share of each keyframe index's draws on its keyframe observation, in (0, 1) "
                        "(default: uniform over its samples; the cpu budgets use 0.5)")
    p.add_argument("--arrival-radius", type=_positive_float, default=None, metavar="METRES",
                   help="never draw demo-augmentation frames this close to their target (default: all are "
                        "drawn; the cpu budgets use 0.03)")
    _resume_or_overwrite(p, "continue from OUT/trainer.pt", "replace an earlier `imanip train` in --out")
    _json_option(p, "print one JSON object (the output is one either way)")
    p.add_argument("--set", action="append", metavar="SECTION.NAME=VALUE",
                   help="any other training or policy field, as imanip run's tree names it: "
                        "train.ema_decay=0.999, policy.language_film=true (repeatable; default: the cpu "
                        "size's and TrainConfig's own values)")
    from .cli_report import add_report_options, add_training_extras

    add_training_extras(p, _count, _nonnegative_float)
    add_report_options(p, _count)
    p.set_defaults(func=_cmd_train)

    p = _command(sub, "eval", "roll a policy checkpoint out in the simulator",
                 "Prints a table of success per skill (--json: one JSON object).",
                 "imanip eval runs/base/policy.pt --skills open_drawer,turn_tap --episodes 25 --video runs/videos")
    p.add_argument("checkpoint", nargs="+",
                   help="a policy file; several act as one ensemble (the mixture of their action distributions)")
    p.add_argument("--skills", default=None, metavar="NAMES",
                   help="comma-separated skill names (default: the checkpoint's)")
    p.add_argument("--episodes", type=_count(1), default=25, help="episodes per skill")
    p.add_argument("--max-keyframes", type=_count(1), default=25,
                   help="keyframe actions an episode may take before it ends as a failure")
    _json_option(p)
    p.add_argument("--video", default=None, metavar="DIR",
                   help="film episodes at the control rate, captioned, as DIR/<skill>_ep<i>_<ok|fail>.mp4 "
                        "(default: no videos)")
    p.add_argument("--videos", type=_count(1), default=None, metavar="N",
                   help="with --video: film only the first N episodes of each skill (default: all)")
    p.add_argument("--workers", type=_count(1), default=None, help="processes for the episodes (default: by core count)")
    p.add_argument("--candidates", type=_count(1), default=1, metavar="K",
                   help="fallback decoding: replace a greedy keyframe that is unreachable, repeats the one just "
                        "reached or closes a cycle by the best of the next K-1 ranked alternatives "
                        "(default 1: greedy only)")
    p.add_argument("--seed-base", type=_count(0), default=None, metavar="N",
                   help="episode i runs on seed N + i and asks for variation i %% count (default: the evaluation's "
                        "fixed seeds, disjoint from the demos'; N + 1 pairs each seed of a two-variation skill with "
                        "the other variation)")
    p.add_argument("--guidance", type=_positive_float, default=None, metavar="W",
                   help="instruction guidance: decode the translation heatmap by log p(v|c) + W (log p(v|c) - "
                        "log p(v)), p(v) the mean over the skill's instructions (default: off)")
    p.add_argument("--plausibility", type=_positive_float, default=None, metavar="A",
                   help="with --guidance: voxels below A times the best voxel's probability cannot win "
                        "(default 0.1)")
    p.set_defaults(func=_cmd_eval)

    p = _command(sub, "run", "run a recipe (an experiment composed in Python)",
                 "Every --set value is checked before any demo is recorded; prints each run's table "
                 "(--json: the runs' results as one JSON list).",
                 "imanip run recipes/quickstart.py --set budget=smoke --set methods=heads_contrast,finetune")
    p.add_argument("recipe", help="a recipe file, e.g. recipes/quickstart.py")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a recipe setting (repeatable; default: the recipe's budget=cpu settings); "
                        "dotted keys reach every field: train.ema_decay=0.999, policy.conv_norm=group")
    p.add_argument("--print-config", action="store_true",
                   help="print the resolved configuration tree as JSON and exit (nothing runs)")
    p.add_argument("--out", default=None, help="experiment folder (default: runs/<recipe>_<budget>)")
    _resume_or_overwrite(p, "continue the runs found in --out",
                         "replace this experiment's earlier runs in --out (nothing else there is touched)")
    p.add_argument("--stop-after-stage", type=_count(0), default=None, metavar="K",
                   help="end every run once stage K is trained, evaluated and saved; --resume continues it "
                        "(default: run every stage)")
    p.add_argument("--eval-cache", default=None, metavar="DIR",
                   help="keep closed-loop results in DIR (default: OUT/eval_cache; 'none': off)")
    _json_option(p, "print the runs' results as one JSON list (the tables go to stderr)")
    p.set_defaults(func=_cmd_run)

    p = _command(sub, "report", "report one run, or compare several",
                 "One run: its markdown report; several: a comparison table.",
                 "imanip report runs/quickstart_cpu/heads_contrast_seed0 runs/quickstart_cpu/finetune_seed0 --paired")
    p.add_argument("runs", nargs="+", help="run folders (or results.json files)")
    _json_option(p, "print the report or the comparison as one JSON object")
    p.add_argument("--write", action="store_true",
                   help="also (re)write the run's report.md and plots/ (default: only print)")
    p.add_argument("--paired", action="store_true",
                   help="with several runs, also compare every two methods of a scenario episode by episode "
                        "(same evaluation seeds; runs matched on their seed): difference, 95 %% interval, "
                        "McNemar's exact test")
    p.set_defaults(func=_cmd_report)
    from .cli_study import add_study_command

    add_study_command(sub, _command)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra and getattr(args, "command", None) == "run":
        # `imanip run R --steps 800` is `--set steps=800`: an experiment key is its own flag
        from .recipes import flag_pairs

        try:
            args.set = (args.set or []) + flag_pairs(extra, "imanip run")
        except ValueError as exc:
            parser.error(str(exc))
    elif extra:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    # what a results file records as the command that made it
    args.argv = list(sys.argv[1:] if argv is None else argv)
    import logging

    # TorchRL announces every storage it allocates at INFO.
    logging.getLogger("torchrl").setLevel(logging.INFO if args.verbose else logging.WARNING)
    from .files import DataFileError, FolderLocked

    try:
        if args.suite_package:
            from .registry import use_suite

            use_suite(args.suite_package)
        return int(args.func(args) or 0)
    except (DataFileError, FolderLocked, FileExistsError, FileNotFoundError, ValueError, KeyError) as exc:
        # Bad input reaches here from any command: one line, never a traceback.
        return _fail(args.command, exc)


if __name__ == "__main__":
    sys.exit(main())

"""Experiments: demos recorded once and cached, methods run on a scenario, reports written.

This is what recipes compose. A run directory per (method, seed) holds ``results.json``,
``report.md``, ``plots/`` and ``logs/``; the experiment folder holds ``comparison.md``
when several runs were made.
"""

from __future__ import annotations

import os
import shlex
import sys
import time
from pathlib import Path
from typing import Optional

from .experiment_config import EVAL_CACHE, EXPERIMENT_KEYS, ExperimentConfig, method_from  # noqa: F401 (EXPERIMENT_KEYS, method_from: for recipes)
from . import distributed as dist_utils
from .continual import ContinualLearner, LearnerConfig, Scenario
from .continual.probe import JsonlSink, StageProbe, probe_sets, read_probe
from .console import log
from .data.demo_cache import prepare_datasets
from .data.recovery import recovery_config
from .evaluation.simulator import sim_evaluator
from .loggers import make_logger
from .hardware import hardware
from .files import atomic_write_json, atomic_write_text, claim_output, load_tensors, read_json
from .registry import skills
from .report.compare import compare_runs, comparison_table
from .report.plots import write_plots
from .report.tables import markdown_report, success_table
from .suite import Suite


def skill_order(cfg) -> list[str]:
    """The experiment's skills in order: its ``skills``, else its suite's (a registered
    suite name or a suite JSON file), each checked against the registered skills."""

    get = cfg.get if isinstance(cfg, dict) else (lambda k, d=None: cfg.value(k))
    suites = skills().suites
    if get("skills"):
        order = list(get("skills"))
    else:
        suite = get("suite", "paper")
        if suite in suites:
            order = list(suites[suite].skills)
        elif Path(suite).is_file():
            order = list(Suite.from_json(suite).skills)
        else:
            raise ValueError(f"suite {suite!r}: not a known suite ({sorted(suites)}) nor a JSON file")
    skills().check(order)
    return order


def finish_run(doc: dict, run_dir: Path) -> Path:
    report = run_dir / "report.md"
    atomic_write_text(report, markdown_report(doc))
    write_plots(doc, run_dir / "plots")
    return report


#: experiment keys that do not change what a run computes: resuming may change them
NOT_SETTINGS = frozenset({"methods", "seeds", "overwrite", "logger", "videos", "eval_cache", "data_dir",
                          "stop_after_stage", "probe_at", "probe_heldout_demos", "probe_heldout_seed", "probe_samples",
                          "probe_log_every"})

#: the probe's reports inside a run folder
PROBE_FILE = "probe.jsonl"


def run_settings_of(cfg) -> dict:
    """The keys a resumed run must agree on; the open sections and the new skills' demo
    counts only when they hold something (runs started before they existed stay resumable)."""
    return {k: v for k, v in cfg.to_dict().items()
            if k not in NOT_SETTINGS and not (k in ("train", "policy_overrides") and not v)
            and not (k in ("new_demos", "new_variations_per_scene") and v is None)}


def process_command() -> str:
    """This process's command line as a user types it (``imanip run recipes/quickstart.py ...``;
    ``python -m imanip.cli run ...`` is written the same way)."""
    if not sys.argv or not sys.argv[0]:
        return ""
    program = Path(sys.argv[0])
    name = "imanip" if program.name in ("cli.py", "__main__.py") and program.parent.name == "imanip" else program.name
    return shlex.join([name] + sys.argv[1:])


def learner_config(cfg: ExperimentConfig, seed: int) -> LearnerConfig:
    """The continual learner's configuration of one run (seed ``seed``) of ``cfg``."""
    return LearnerConfig(train=cfg.train_config(seed), base_steps=cfg.learner.base_steps, policy=cfg.policy.size,
                         seed=int(seed), base_policy=cfg.learner.base_policy, keyframe_share=cfg.learner.keyframe_share,
                         arrival_radius=cfg.learner.arrival_radius, policy_overrides=dict(cfg.policy.overrides))


def _published_complete(run_dir: Path, stages: int) -> bool:
    """Whether ``run_dir`` holds a run that completed all ``stages`` whose ``run.pt`` was left
    out (its ``run.json`` sidecar, written with it, names the completed stages)."""
    sidecar = run_dir / "run.json"
    if not sidecar.is_file():
        return False
    meta = read_json(sidecar, "run checkpoint's sidecar")
    return meta.get("kind") == "imanip.run" and meta.get("completed") == stages


def run_experiment(cfg, out: str | Path, resume: bool = False, overwrite: bool = False,
                   stop_after_stage: Optional[int] = None) -> list[dict]:
    """Run every method x seed of ``cfg`` (an :class:`ExperimentConfig` or its dict) on its
    scenario; returns the runs' results.

    ``out`` must be empty, or hold this experiment's own runs and ``resume`` (continue
    them) or ``overwrite`` (delete those runs, nothing else) be given. A run resumed under
    other settings (steps, episodes, skill order...) is refused, naming the keys.

    ``stop_after_stage=K`` (or the experiment key of that name): every run ends once its
    stage ``K`` is trained, evaluated and saved (one piece of a study); ``resume``
    continues them from stage ``K + 1``.

    Under ``torchrun`` every rank calls this: rank 0 records the demos (the others load
    them), and writes results, reports and plots.
    """

    out = Path(out)

    cfg = ExperimentConfig.from_dict(cfg)
    if stop_after_stage is None:
        stop_after_stage = cfg.learner.stop_after_stage
    scenario = Scenario.parse(cfg.learner.scenario, skill_order(cfg), known=skills().classes)
    if stop_after_stage is not None and stop_after_stage >= len(scenario):
        raise ValueError(f"stop_after_stage {stop_after_stage}: {scenario.spec} has stages 0..{len(scenario) - 1}")
    methods = [method_from(cfg, m) for m in cfg.method.methods]
    if dist_utils.is_main():
        owned = [f"{m.name}_seed{seed}" for m in methods for seed in cfg.learner.seeds] + ["comparison.md", EVAL_CACHE]
        claim_output(out, owned, overwrite=overwrite or cfg.run.overwrite, command="imanip run",
                     resumable=resume)
    dist_utils.barrier()
    t_demos = time.perf_counter()
    with dist_utils.main_first():
        shared = dict(recovery=recovery_config(cfg.data.recovery), variation_order=cfg.data.variation_order,
                      workers=1 if dist_utils.world_size() > 1 else (os.cpu_count() or 1))
        base = scenario.stages[0].new
        datasets = prepare_datasets(base, cfg.data.demos, cfg.data.data_dir, variations_per_scene=cfg.data.variations_per_scene, **shared)
        datasets.update(prepare_datasets(scenario.skills[len(base):], cfg.data.new_demos or cfg.data.demos, cfg.data.data_dir,
                                         variations_per_scene=cfg.data.new_variations_per_scene or cfg.data.variations_per_scene,
                                         **shared))
        heldout = {}
        if cfg.probe.at and cfg.probe.heldout_demos:
            heldout = prepare_datasets(scenario.skills, cfg.probe.heldout_demos, cfg.data.data_dir,
                                       seed=cfg.probe.heldout_seed, variation_order=cfg.data.variation_order,
                                       workers=shared["workers"])
    sets = probe_sets(datasets, heldout, cfg.probe.samples, seed=0) if cfg.probe.at else None
    demo_seconds = round(time.perf_counter() - t_demos, 1)
    main = dist_utils.is_main()
    evaluate = sim_evaluator(cfg.eval.episodes, cfg.eval.max_keyframes, videos=cfg.eval.videos, candidates=cfg.eval.candidates,
                             cache_dir=cfg.eval_cache_dir(out), log=log)
    docs = []
    for method in methods:
        for seed in cfg.learner.seeds:
            run_dir = out / f"{method.name}_seed{seed}"
            done = run_dir / "run.pt"
            if (run_dir / "results.json").is_file() and not done.exists():
                # A finished run may be kept without its checkpoint (the weights are what take the
                # room): its sidecar still says how many stages it completed.
                if not (resume and _published_complete(run_dir, len(scenario))):
                    raise ValueError(f"{run_dir}: holds results from another run; choose another --out")
                docs.append(read_json(run_dir / "results.json", "results file"))
                if main:
                    log(f"{run_dir}: already complete (results kept without run.pt)")
                continue
            if done.exists() and resume:
                completed = load_tensors(done, "run checkpoint").get("completed")
                if completed == len(scenario) or (stop_after_stage is not None and completed > stop_after_stage):
                    kept = read_json(run_dir / "results.json", "results file")
                    if completed < len(scenario):
                        kept["stopped_after_stage"] = completed - 1
                    docs.append(kept)
                    if main:
                        log(f"{run_dir}: already complete")
                    continue
            lcfg = learner_config(cfg, seed)
            log(f"{method.name} seed {seed} on {scenario.spec}: {list(scenario.skills)}")
            observers = []
            if sets is not None:
                emit = JsonlSink(run_dir / PROBE_FILE, log=log) if main else (lambda row: None)
                observers.append(StageProbe(at=tuple(cfg.probe.at), log_every=cfg.probe.log_every).watch(sets, emit))
            learner = ContinualLearner(
                scenario, method, datasets, evaluate, run_dir,
                lcfg, logger=make_logger(cfg.run.logger, run_dir, f"{method.name}_seed{seed}"), log=log,
                settings=run_settings_of(cfg), observers=observers,
            )
            t_run = time.perf_counter()
            doc = learner.run(resume=resume, stop_after_stage=stop_after_stage)
            # what a published results file names beside its numbers: how it was made, on what,
            # in how long (this invocation's: a resumed run counts only what it ran now)
            doc.update(command=process_command(), hardware=hardware(),
                       wall_seconds=dict(demos=demo_seconds, run=round(time.perf_counter() - t_run, 1)))
            if main:
                atomic_write_json(run_dir / "config.json", cfg.tree())
            doc["config"] = cfg.to_dict()
            if (run_dir / PROBE_FILE).is_file():
                doc["probe"] = read_probe(run_dir / PROBE_FILE)
            docs.append(doc)
            if not main:
                continue

            atomic_write_json(run_dir / "results.json", doc)
            print(f"\n{method.name} (seed {seed}) on {scenario.spec}\n")
            print(success_table(doc))
            if "stopped_after_stage" in doc:
                print(f"\nstopped after stage {doc['stopped_after_stage']}: the same command with --resume "
                      "continues it")
                continue
            report = finish_run(doc, run_dir)
            print(f"\nreport: {report}")
    if any("stopped_after_stage" in d for d in docs):
        return docs
    if len(docs) > 1 and main:
        table = comparison_table(compare_runs(docs))

        atomic_write_text(out / "comparison.md", table + "\n")
        print("\n" + table + f"\n\ncomparison: {out / 'comparison.md'}")
    return docs

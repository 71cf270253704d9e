"""The continual learner: a scenario's stages, one after another, resumable.

Per stage: the method's plugins grow and freeze the model and keep a teacher, the stage
trains on its skills' data (which replay mixes with its memory) and the plugins' losses,
replay selects exemplars and EWC consolidates, every learned skill is evaluated, and the
whole run is checkpointed. Training checkpoints
itself inside a stage, so ``run(resume=True)`` continues from wherever the run stopped and
reaches the results of an uninterrupted run with the same seed.

Under ``torchrun`` every rank runs this loop; training is data-parallel (see
:class:`~imanip.training.trainer.StageTrainer`), and rank 0 alone selects exemplars,
evaluates and writes the run, handing its choices to the other ranks, so all ranks hold
the same memory and results.

Run folder::

    run.pt, run.json  completed stages, the model, each plugin's state (EWC's Fisher, the
                      name of the replay memory), results so far (data only, atomic;
                      run.json describes it and holds its checksum)
    memory_<k>/       the replay plugin's memory after k completed stages (the one run.pt names)
    stage_<i>/trainer.pt   the resumable state of the stage in progress
    results.json      scenario, method, per-stage success and accounting, metrics
    .lock             held while a process works in the folder

Each stage's randomness (growth of prompts and W_Q/W_K, dropout, sampling, augmentation)
is derived from the run seed and the stage index, never from what ran before in the
process, so a run killed at any moment and resumed ends with the weights and results of
an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Mapping, Optional, Sequence

import torch

from .. import distributed as dist_utils
from ..files import DataFileError, atomic_write_text, folder_lock, load_tensors, save_described
from ..models.factory import build_policy, policy_state
from ..training.checkpoint import load_policy, save_policy
from ..models.factory import make_policy
from ..training.stage import build_stage
from ..training.trainer import TrainConfig, seed_everything
from .methods import Method
from .metrics import compute_metrics
from .plugins import PluginCallbacks, StageContext
from .probe import StageProbe
from .scenario import Scenario
from ..evaluation.evaluator import Evaluator, as_evaluator
from .settings import run_settings, settings_diff

# An evaluator (imanip.evaluation.evaluator.Evaluator) answers {skill: rate}, or
# {skill: {"success": rate, ...}} with per-episode lists that the stage's record keeps:
OUTCOME_FIELDS = (("seed", "per_episode_seed"), ("variation", "per_episode_variation"), ("success", "per_episode"),
                  ("keyframes", "per_episode_keyframes"), ("reason", "per_episode_reason"),
                  ("clock_decided", "per_episode_clock_decided"))


def split_evaluation(result: Mapping) -> tuple[dict, dict]:
    """An evaluator's answer -> (rate per skill, per-episode outcomes per skill).

    Outcomes are kept for the skills whose answer lists its episodes: ``{"seed": [...],
    "variation": [...], "success": [...], "keyframes": [...], "reason": [...]}`` (the fields
    it gave), the same seeds across methods making paired comparisons possible."""
    rates, outcomes = {}, {}
    for skill, value in result.items():
        if isinstance(value, Mapping):
            if "success" not in value:
                raise ValueError(f"evaluator: the answer for {skill!r} has no 'success' rate (keys {sorted(value)})")
            rates[skill] = float(value["success"])
            rows = {name: list(value[key]) for name, key in OUTCOME_FIELDS if key in value}
            if "success" in rows:
                rows["success"] = [bool(x) for x in rows["success"]]
                outcomes[skill] = rows
        else:
            rates[skill] = float(value)
    return rates, outcomes


@dataclass
class LearnerConfig:
    train: TrainConfig = field(default_factory=TrainConfig)
    #: steps of the base stage (default: ``train.steps``)
    base_steps: Optional[int] = None
    policy: str = "cpu"
    policy_overrides: dict = field(default_factory=dict)
    #: start from this trained policy checkpoint instead of a fresh model
    base_policy: Optional[str] = None
    seed: int = 0
    #: samples per forward pass when replay scores a skill's samples
    stats_batch: int = 8
    memory_capacity: int = 100_000
    #: share of each keyframe index's draws on its keyframe observations (None: uniform within)
    keyframe_share: Optional[float] = None
    #: demo-augmentation frames this close (metres) to their target are never drawn (None: all are)
    arrival_radius: Optional[float] = None


def stage_seed(seed: int, stage: int) -> int:
    """The seed of everything random in one stage of a run."""
    return int(seed) * 1000 + int(stage)


def count_parameters(module) -> tuple[int, int]:
    params = list(module.parameters())
    return sum(p.numel() for p in params if p.requires_grad), sum(p.numel() for p in params)


class ContinualLearner:
    """The stage loop as a template; the method's plugins fill it in (see
    :mod:`imanip.continual.plugins.base` for the hooks and their order)."""

    def __init__(self, scenario: Scenario, method: Method, datasets: Mapping, evaluate: Evaluator,
                 out: str | Path, config: Optional[LearnerConfig] = None, logger=None, log: Callable = print,
                 settings: Optional[Mapping] = None, observers: Sequence = ()):
        """``settings``: what else decides the run's outcome (demos, episodes, ...), stored with
        the skill order and ``config``; resuming under other settings is refused.
        ``observers``: plugins that measure and change nothing (a
        :class:`~imanip.continual.probe.StageProbe`): they run after the method's plugins
        and are not part of the method, so a run resumes with or without them."""
        config = LearnerConfig() if config is None else config
        missing = [s for s in scenario.skills if s not in datasets]
        if missing:
            raise ValueError(f"ContinualLearner: no dataset for skills {missing}")
        self.scenario = scenario
        self.method = method
        self.datasets = datasets
        self.evaluate = as_evaluator(evaluate)
        self.out = Path(out)
        self.config = config
        self.logger = logger
        self.log = log
        self.skill_ids = {s: i for i, s in enumerate(scenario.skills)}
        self.settings = run_settings(scenario.skills, config, settings)
        self.observers = list(observers)

    # -- pieces ---------------------------------------------------------------------------
    def _new_policy(self):
        bounds = self.datasets[self.scenario.skills[0]].meta.get("bounds")
        if self.config.base_policy:
            module, ckpt = load_policy(self.config.base_policy)
            have = [round(float(x), 6) for x in module.policy.config.scene_bounds]
            if bounds is not None and have != [round(float(x), 6) for x in bounds]:
                raise ValueError(f"{self.config.base_policy}: trained for scene bounds {have}, the data has {list(bounds)}")
            if module.policy.skills:
                raise ValueError(f"{self.config.base_policy}: already grown for skills {module.policy.skills}; "
                                 "start from a policy without prompts (a finetune or joint run's "
                                 "policies/stage_0.pt, or imanip train's policy.pt)")
            trained, base = list(ckpt.get("skills") or []), list(self.scenario.stages[0].new)
            if trained and sorted(trained) != sorted(base):
                raise ValueError(f"{self.config.base_policy}: trained on skills {trained}, but the scenario's base "
                                 f"stage is {base}")
            self.log(f"starting from {self.config.base_policy} (trained on {ckpt.get('skills')})")
            return module
        # The base stage's data fixes the proprio standardisation for every later stage.
        base = [self.datasets[s] for s in self.scenario.stages[0].new]
        return make_policy(self.config.policy, bounds, self.config.seed, datasets=base, **self.config.policy_overrides)

    def _stage_config(self, stage) -> TrainConfig:
        c = self.config.train
        steps = self.config.base_steps if (stage.index == 0 and self.config.base_steps is not None) else c.steps
        return replace(c, steps=steps, seed=stage_seed(self.config.seed, stage.index))

    def _lr_scales(self, ctx: StageContext) -> dict:
        scales, by = {}, {}
        for p in self.plugins:
            for group, scale in p.learning_rates(ctx).items():
                if group in scales and scales[group] != scale:
                    raise ValueError(f"plugins {by[group]} and {p.kind} set the learning rate of {group!r} "
                                     f"to {scales[group]} and {scale} times the stage's")
                scales[group], by[group] = scale, p.kind
        return scales

    def _hook(self, name: str, ctx: StageContext) -> None:
        for plugin in self.plugins:
            getattr(plugin, name)(ctx)

    # -- state ----------------------------------------------------------------------------
    def _save_run(self, module, results, completed: int) -> None:
        if not dist_utils.is_main():
            return
        spec = self.method.spec()
        plugins = {p.kind or type(p).__name__: p.save(self.out, completed) for p in self.plugins}
        policy = policy_state(module)
        save_described(
            dict(completed=completed, policy=policy, plugins=plugins, results=results, method=spec,
                 scenario=self.scenario.spec, settings=self.settings),
            self.out / "run.pt",
            dict(kind="imanip.run", completed=completed, method=spec, scenario=self.scenario.spec,
                 policy_config=policy["config"], seed=self.config.seed, settings=self.settings),
        )
        for p in self.plugins:
            p.committed(self.out, plugins[p.kind or type(p).__name__])
        self._write_results(results)

    def _results_doc(self, stages: list) -> dict:
        doc = dict(
            scenario=self.scenario.spec, method=self.method.name, seed=self.config.seed,
            skills=list(self.scenario.skills), stages=stages,
        )
        if stages:
            doc["metrics"] = compute_metrics(stages)
        return doc

    def _write_results(self, stages: list) -> dict:
        doc = self._results_doc(stages)
        atomic_write_text(self.out / "results.json", json.dumps(doc, indent=1))
        return doc

    def _resume(self, run_file: Path):
        state = load_tensors(run_file, "run checkpoint")
        needed = ("completed", "policy", "results", "method", "scenario", "plugins")
        if not isinstance(state, dict) or any(k not in state for k in needed):
            have = sorted(state) if isinstance(state, dict) else type(state).__name__
            raise DataFileError(f"{run_file}: not a run checkpoint of this version (needs {list(needed)}, has {have}); "
                                "start the run in a new folder")
        spec = self.method.spec()
        # runs written when the probe travelled among the method's plugins resume without it
        stored = dict(state["method"], plugins=[p for p in state["method"].get("plugins", [])
                                                if p.get("kind") != StageProbe.kind])
        if state["scenario"] != self.scenario.spec or stored != spec:
            raise ValueError(
                f"{run_file}: holds {state['method']['name']} {state['method'].get('plugins')} on {state['scenario']}, "
                f"not {spec['name']} {spec['plugins']} on {self.scenario.spec}"
            )
        # Checkpoints from before settings were stored resume on the scenario and method alone.
        changed = settings_diff(state["settings"], self.settings) if "settings" in state else []
        if changed:
            raise ValueError(f"{run_file}: the run was started with other settings; resume it with the same "
                             "configuration, or start a new run in another folder. Differs: " + "; ".join(changed))
        module = build_policy(state["policy"], str(run_file))
        for p in self.plugins:
            p.load(self.out, state["plugins"].get(p.kind or type(p).__name__))
        completed = state["completed"]
        for t in range(completed):  # a crash after a stage's end can leave its trainer state
            shutil.rmtree(self.out / f"stage_{t}", ignore_errors=True)
        self.log(f"resuming {self.method.name} on {self.scenario.spec}: {completed} stage(s) done")
        return completed, state["results"], module

    # -- the loop -------------------------------------------------------------------------
    def run(self, resume: bool = False, stop_in_stage: Optional[tuple[int, int]] = None,
            stop_after_stage: Optional[int] = None) -> dict:
        """Run every stage. ``stop_in_stage=(stage, steps)`` stops that stage after ``steps``
        training steps, as a crash would (for testing resumption). ``stop_after_stage=K``
        ends the run cleanly once stage ``K`` is trained, evaluated and saved: a piece of a
        study; ``resume`` continues with stage ``K + 1``. The returned results document then
        says ``stopped_after_stage``."""
        if stop_after_stage is not None and not 0 <= int(stop_after_stage) < len(self.scenario.stages):
            raise ValueError(f"stop_after_stage must name a stage in 0..{len(self.scenario.stages) - 1}, "
                             f"got {stop_after_stage!r}")
        self._stop_after = None if stop_after_stage is None else int(stop_after_stage)
        self.out.mkdir(parents=True, exist_ok=True)
        # Only rank 0 writes; the lock keeps a second launch out of the folder.
        if not dist_utils.is_main():
            return self._run(resume, stop_in_stage)
        with folder_lock(self.out):
            return self._run(resume, stop_in_stage)

    def _run(self, resume: bool, stop_in_stage: Optional[tuple[int, int]]) -> dict:
        # A plugin's state lives in what start() creates, so the method's own plugin objects
        # run (another run's start() resets them); the observers follow the method's plugins.
        self.plugins = list(self.method.plugins) + self.observers
        for p in self.plugins:
            p.start(self.config)
        run_file = self.out / "run.pt"
        completed, results, module = 0, [], None
        if run_file.exists():
            if not resume:
                raise ValueError(f"{self.out} already holds a run: resume it (--resume) or choose another --out")
            completed, results, module = self._resume(run_file)
        if module is None:
            module = self._new_policy()
        #: the policy being trained (after run(): the final one)
        self.module = module

        for stage in self.scenario.stages[completed:]:
            t0 = time.perf_counter()
            # Growth draws new prompts and W_Q/W_K columns from the process-wide generator.
            seed_everything(stage_seed(self.config.seed, stage.index))
            cfg = self._stage_config(stage)
            ctx = StageContext(module=module, stage=stage, datasets=self.datasets, skill_ids=self.skill_ids,
                               config=self.config, train=cfg, out=self.out, log=self.log)
            self._hook("before_stage", ctx)
            self._hook("grow", ctx)
            module.policy.freeze(list(module.policy.parameter_groups()), frozen=False)
            self._hook("freeze_parameters", ctx)
            skills = tuple(stage.new)
            for p in self.plugins:
                skills = tuple(p.training_skills(ctx, skills))
            ctx.skills = skills
            stage_dir = self.out / f"stage_{stage.index}"
            callbacks = PluginCallbacks(self.plugins, ctx)

            def wrap_source(source, ctx=ctx):
                for p in self.plugins:
                    source = p.batch_source(ctx, source)
                return source

            trainer = build_stage(
                module, [self.datasets[s] for s in skills], cfg, skill_ids=[self.skill_ids[s] for s in skills],
                keyframe_share=self.config.keyframe_share, arrival_radius=self.config.arrival_radius,
                wrap_source=wrap_source, extra_losses=lambda ctx=ctx: [loss for p in self.plugins for loss in p.losses(ctx)],
                checkpoint=stage_dir / "trainer.pt", logger=self.logger, tag=f"stage{stage.index}",
                callbacks=[callbacks] if callbacks else [], lr_scales=self._lr_scales(ctx))
            # what the stage will end on, for plugins that measure the model mid-stage
            ctx.averaged = trainer.averaged
            trainable, total = count_parameters(module)
            self.log(f"stage {stage.index}: new {list(stage.new)}, {trainable}/{total} trainable parameters")
            stop = stop_in_stage[1] if stop_in_stage and stop_in_stage[0] == stage.index else None
            result = trainer.fit(resume=True, stop_after=stop)
            ctx.averaged = contextlib.nullcontext  # the trainer (its optimiser, its average) is done
            if stop is not None and result.steps < cfg.steps:
                return dict(stopped_at=(stage.index, result.steps))
            self._hook("after_training", ctx)
            module.eval()
            success, outcomes = None, None
            if dist_utils.is_main():
                # Each stage's policy stays (data-only, with its sidecar): a later run's
                # base_policy, imanip eval's input, a video's subject.
                bounds = self.datasets[self.scenario.skills[0]].meta.get("bounds")
                save_policy(module, self.out / "policies" / f"stage_{stage.index}.pt", skills=list(stage.learned),
                            stage=stage.index, method=self.method.spec(), scenario=self.scenario.spec,
                            **({"bounds": list(bounds)} if bounds is not None else {}))
                t_eval = time.perf_counter()
                answer = self._evaluate(module, stage)
                eval_seconds = round(time.perf_counter() - t_eval, 2)
                success, outcomes = split_evaluation(answer)
                cached = sorted(s for s, v in answer.items() if isinstance(v, Mapping) and v.get("cached"))
            else:
                eval_seconds, cached = None, []
            success, outcomes, eval_seconds, cached = dist_utils.broadcast_object((success, outcomes, eval_seconds, cached))
            record = dict(
                new=list(stage.new), learned=list(stage.learned), success=success,
                trainable_params=trainable, total_params=total, steps=result.steps,
                steps_to_plateau=result.steps_to_plateau,
                final_loss=None if result.final_loss != result.final_loss else result.final_loss,  # NaN: no steps
                seconds=round(time.perf_counter() - t0, 2), eval_seconds=eval_seconds, memory={},
            )
            if outcomes:
                record["outcomes"] = outcomes
            if cached:
                record["cached"] = cached  # skills whose episodes the evaluation cache answered
            for p in self.plugins:
                record.update(p.stage_record(ctx))
            results.append(record)
            self._save_run(module, results, stage.index + 1)
            dist_utils.barrier()
            if dist_utils.is_main():
                shutil.rmtree(stage_dir, ignore_errors=True)
            self.log(f"stage {stage.index} done: " + ", ".join(f"{k} {v:.2f}" for k, v in success.items()))
            self._log_stage(stage.index, results)
            if self._stop_after == stage.index and stage.index + 1 < len(self.scenario.stages):
                self.log(f"stopping after stage {stage.index} as asked; resume continues with stage {stage.index + 1}")
                return dict(self._results_doc(results), stopped_after_stage=stage.index)
        if not dist_utils.is_main():
            return self._results_doc(results)
        doc = self._write_results(results)
        self._log_run(doc)
        return doc

    def _evaluate(self, module, stage):
        return self.evaluate(module, list(stage.learned), stage=stage.index, out=self.out, logger=self.logger)

    # -- the logger -----------------------------------------------------------------------
    def _log_stage(self, t: int, results: list) -> None:
        """Per-skill success and Old/New/All after stage ``t``, at step ``t`` (the stage axis)."""
        if self.logger is None or not dist_utils.is_main():
            return
        for skill, rate in results[-1]["success"].items():
            self.logger.log_scalar(f"success/{skill}", float(rate), step=t)
        metrics = compute_metrics(results)
        for name in ("old", "new", "all"):
            value = metrics[name][t]
            if value is not None:
                self.logger.log_scalar(f"continual/{name}", float(value), step=t)
        self.logger.log_scalar("cost/trainable_params", float(results[-1]["trainable_params"]), step=t)
        self.logger.log_scalar("cost/stage_seconds", float(results[-1]["seconds"]), step=t)

    def _log_run(self, doc: dict) -> None:
        """The run's summary metrics and its configuration, once it is complete."""
        if self.logger is None or len(doc["stages"]) != len(self.scenario):
            return
        last = len(doc["stages"]) - 1
        for key in ("base", "avg_old", "avg_new", "avg_all", "forgetting", "bwt", "fwt"):
            value = doc["metrics"].get(key)
            if isinstance(value, (int, float)):
                self.logger.log_scalar(f"summary/{key}", float(value), step=last)
        hparams = dict(scenario=self.scenario.spec, seed=self.config.seed, policy=self.config.policy,
                       base_steps=self.config.base_steps, base_policy=self.config.base_policy or "",
                       **{f"method.{k}": v for k, v in self.method.options().items()},
                       **{f"train.{k}": v for k, v in asdict(self.config.train).items()})
        if hasattr(self.logger, "log_hparams"):
            self.logger.log_hparams({k: (v if isinstance(v, (int, float, str, bool)) else str(v))
                                     for k, v in hparams.items()})

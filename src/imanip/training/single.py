"""Multi-task training of one policy on recorded datasets (``imanip train``)."""

from __future__ import annotations

import time
from contextlib import nullcontext
from pathlib import Path
from typing import Optional


from ..models import factory
from .checkpoint import save_policy
from .stage import build_stage
from ..config_sections import train_section
from .trainer import TrainResult, steps_to_plateau
from .. import distributed as dist_utils
from ..data.dataset import KeyframeDataset
from ..files import atomic_write_json, claim_output, folder_lock


#: what ``train_policy`` writes into its ``out`` folder (all ``--overwrite`` deletes); the
#: learning files only with a report (``report=``)
TRAIN_OUTPUTS = ("policy.pt", "policy.json", "trainer.pt", "trainer.json", "train.json", "logs",
                 "learning.json", "learning.jsonl")


def train_policy(data, out, config="cpu", steps=3000, batch_size=4, lr=1e-3, seed=0, resume=False, augment=True,
                 balance="keyframe", warmup_steps=100, grad_clip=1.0, overwrite=False, keyframe_share=None,
                 arrival_radius=None, train_options=None, policy_options=None, *, demos=0, drop_recovery=False,
                 instruction_contrast=0.0, contrast_samples=0, stop_at: Optional[int] = None, report=None,
                 threads=0) -> dict:
    """One stage on recorded skills. ``keyframe_share`` and ``arrival_radius`` are the batch
    sampler's (:class:`~imanip.data.sampling.KeyframeSampler`), as the budgets set them;
    ``train_options`` and ``policy_options`` any other TrainConfig and PolicyConfig fields
    (the configuration tree's ``train.*`` and ``policy.*``).

    ``demos`` trains on each dataset's first demos only, ``drop_recovery`` without its
    recovery samples; ``instruction_contrast`` weights :mod:`imanip.objectives.instruction_contrast`
    (on at most ``contrast_samples`` of a batch; 0: all). ``stop_at`` ends the call after that
    step of the full schedule (checkpointed; ``resume`` continues it). ``report``, a
    :class:`~imanip.training.learning_report.ReportOptions`, adds the curve and offline probe
    (OUT/learning.jsonl as it runs), held-out demos, closed loop and the summary file.
    """
    train_options, policy_options = dict(train_options or {}), dict(policy_options or {})
    # Every setting checked before anything is read or written.
    cfg = train_section(dict(steps=steps, batch_size=batch_size, lr=lr, augment=augment, warmup_steps=warmup_steps,
                             grad_clip=grad_clip or None, **train_options)).train_config(seed)
    if config not in factory.SIZES:
        raise ValueError(f"policy config must be one of {sorted(factory.SIZES)}, got {config!r}")
    factory.SIZES[config](**policy_options).validate()
    _check_options(demos, instruction_contrast, contrast_samples, stop_at, threads)
    if report is not None:
        report.check(cfg)
    if threads:
        import torch

        torch.set_num_threads(threads)
    from torchrl.record.loggers.csv import CSVLogger

    dist_utils.init_from_env()  # under torchrun: data-parallel, rank 0 writes
    datasets = _training_sets(data, demos, drop_recovery)
    bounds = datasets[0].meta["bounds"]
    skills = list(dict.fromkeys(d.skill for d in datasets))
    out = Path(out)
    owned = TRAIN_OUTPUTS
    if report is not None and report.summary_path(out).parent.resolve() == out.resolve():
        owned += (report.summary_path(out).name,)
    if dist_utils.is_main():
        if resume and not (out / "trainer.pt").is_file():
            raise FileNotFoundError(f"{out}: no trainer.pt to resume")
        claim_output(out, owned, overwrite=overwrite, command="imanip train", resumable=resume)
    dist_utils.barrier()
    held = []
    if report is not None:
        from .learning_report import heldout_datasets

        held = heldout_datasets(report, skills)
    module = factory.make_policy(config, bounds, seed, datasets=datasets, **policy_options)
    extra = _contrast(module, datasets, instruction_contrast, contrast_samples, cfg) if instruction_contrast else []
    callbacks, watch, raw = _report_callbacks(report, module, datasets, held, cfg, out)
    trainer = build_stage(module, datasets, cfg, balance=balance, keyframe_share=keyframe_share,
                          arrival_radius=arrival_radius, extra_losses=lambda: extra, checkpoint=out / "trainer.pt",
                          logger=CSVLogger("train", log_dir=str(out / "logs")), callbacks=callbacks)
    t = time.perf_counter()
    with folder_lock(out) if dist_utils.is_main() else nullcontext():
        resumed_at = trainer.step if resume and trainer.try_resume() else None
        if watch is not None:
            import dataclasses

            import torch

            watch.emit({"run": dict(skills=skills, train_samples=sum(len(d) for d in datasets),
                                    heldout_samples=sum(len(d) for d in held), threads=torch.get_num_threads(),
                                    params=sum(p.numel() for p in module.parameters()), resumed_at=resumed_at,
                                    config=dataclasses.asdict(module.policy.config), train=dataclasses.asdict(cfg))})
            watch.begin()
        if stop_at is None or trainer.step < stop_at:
            result = trainer.fit(resume=False, stop_after=None if stop_at is None else stop_at - trainer.step)
        else:  # resumed at or past stop_at: nothing to train in this call
            result = TrainResult(trainer.step, 0.0, _mean_tail(trainer.history), steps_to_plateau(trainer.history))
        finished = trainer.step >= cfg.steps
        if not finished:
            trainer.save()  # stopped by stop_at, maybe between two checkpoints
        elif dist_utils.is_main():
            save_policy(module, out / "policy.pt", skills=skills, bounds=bounds)
    summary = dict(
        out=str(out), skills=skills, steps=result.steps, final_loss=round(result.final_loss, 4),
        steps_to_plateau=result.steps_to_plateau, seconds=round(time.perf_counter() - t, 1),
        steps_run=result.steps_run,
        steps_per_s=round(result.steps_run / max(result.seconds, 1e-9), 2) if result.steps_run else None,
        trainable_params=sum(p.numel() for p in module.parameters() if p.requires_grad),
        total_params=sum(p.numel() for p in module.parameters()),
    )
    if resumed_at is not None:
        summary["resumed_at"] = resumed_at
    if not finished:
        summary["stopped_at"] = trainer.step
    if dist_utils.is_main():
        atomic_write_json(out / "train.json", summary)
        if report is not None and finished:
            from .learning_report import learning_summary

            doc = learning_summary(watch, report, module, skills, out / "policy.pt", raw=raw,
                                   average=trainer.average is not None)
            summary["summary"] = str(atomic_write_json(report.summary_path(out), doc))
    return summary


def _check_options(demos, instruction_contrast, contrast_samples, stop_at, threads) -> None:
    for name, value in (("--demos", demos), ("--contrast-samples", contrast_samples), ("--threads", threads)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    if not float(instruction_contrast) >= 0:
        raise ValueError(f"--instruction-contrast must be a weight >= 0, got {instruction_contrast!r}")
    if contrast_samples and not instruction_contrast:
        raise ValueError("--contrast-samples sets how many samples the instruction contrast takes: "
                         "give --instruction-contrast WEIGHT too")
    if stop_at is not None and (isinstance(stop_at, bool) or not isinstance(stop_at, int) or stop_at < 1):
        raise ValueError(f"--stop-at must be a step >= 1, got {stop_at!r}")


def _training_sets(data, demos: int, drop_recovery: bool) -> list:
    datasets = [KeyframeDataset.load(d) for d in data]
    if not datasets:
        raise ValueError("imanip train: no datasets given (--data)")
    bounds = datasets[0].meta["bounds"]
    for d in datasets[1:]:
        if d.meta["bounds"] != bounds:
            raise ValueError(f"datasets disagree on scene bounds: {d.meta['bounds']} vs {bounds}")
    if demos:
        datasets = [d.first_episodes(demos) for d in datasets]
    if drop_recovery:
        datasets = [d.without_recovery() for d in datasets]
    return datasets


def _contrast(module, datasets, weight, samples, cfg) -> list:
    from ..objectives.instruction_contrast import InstructionContrastLoss, dataset_alternatives

    try:
        # its own stream, seeded apart from the batches' and the weights'
        return [InstructionContrastLoss(module, dataset_alternatives(datasets), weight=weight,
                                        trans_sigma=cfg.trans_sigma, samples=samples or None, seed=cfg.seed + 4)]
    except ValueError as err:
        raise ValueError(f"--instruction-contrast: {err}") from None


def _report_callbacks(report, module, datasets, held, cfg, out):
    """(callbacks, the watch, the raw-weights keeper) of a report; nothing without one."""
    if report is None:
        return [], None, None
    from ..continual.probe import JsonlSink
    from .learning_watch import LearningWatch, watch_sets
    from .raw_weights import RawWeights

    sink = JsonlSink(out / "learning.jsonl") if dist_utils.is_main() else None
    watch = LearningWatch(module, watch_sets(datasets, held, report.probe_samples, cfg.seed), at=report.probe_steps,
                          log_every=report.log_every, emit=sink)
    callbacks = [watch]
    raw = None
    if cfg.ema_decay is not None and report.raw_episodes:
        raw = RawWeights(module)
        callbacks.append(raw)
    return callbacks, watch, raw


def _mean_tail(history) -> float:
    # what StageTrainer.fit reports as final_loss
    return float(sum(history[-50:]) / len(history[-50:])) if history else float("nan")

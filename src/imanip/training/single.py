"""Multi-task training of one policy on recorded datasets (``imanip train``)."""

from __future__ import annotations

import time
from pathlib import Path


from ..models import factory
from .checkpoint import save_policy
from .stage import build_stage
from .trainer import TrainConfig
from .. import distributed as dist_utils
from ..data.dataset import KeyframeDataset
from ..files import atomic_write_json, claim_output, folder_lock


#: what ``train_policy`` writes into its ``out`` folder (all ``--overwrite`` deletes)
TRAIN_OUTPUTS = ("policy.pt", "policy.json", "trainer.pt", "trainer.json", "train.json", "logs")


def train_policy(data, out, config="cpu", steps=3000, batch_size=4, lr=1e-3, seed=0, resume=False, augment=True,
                 balance="keyframe", warmup_steps=100, grad_clip=1.0, overwrite=False, keyframe_share=None,
                 arrival_radius=None, train_options=None, policy_options=None) -> dict:
    """One stage on recorded skills. ``keyframe_share`` and ``arrival_radius`` are the batch
    sampler's (:class:`~imanip.data.sampling.KeyframeSampler`), as the budgets set them;
    ``train_options`` and ``policy_options`` any other TrainConfig and PolicyConfig fields
    (the configuration tree's ``train.*`` and ``policy.*``)."""
    train_options, policy_options = dict(train_options or {}), dict(policy_options or {})
    # Both configurations checked before anything is read or written.
    cfg = TrainConfig(**dict(dict(steps=steps, batch_size=batch_size, lr=lr, seed=seed, augment=augment,
                                  warmup_steps=warmup_steps, grad_clip=grad_clip or None), **train_options))
    if config not in factory.SIZES:
        raise ValueError(f"policy config must be one of {sorted(factory.SIZES)}, got {config!r}")
    factory.SIZES[config](**policy_options).validate()
    from torchrl.record.loggers.csv import CSVLogger

    dist_utils.init_from_env()  # under torchrun: data-parallel, rank 0 writes
    datasets = [KeyframeDataset.load(d) for d in data]
    bounds = datasets[0].meta["bounds"]
    for d in datasets[1:]:
        if d.meta["bounds"] != bounds:
            raise ValueError(f"datasets disagree on scene bounds: {d.meta['bounds']} vs {bounds}")
    out = Path(out)
    if dist_utils.is_main():
        if resume and not (out / "trainer.pt").is_file():
            raise FileNotFoundError(f"{out}: no trainer.pt to resume")
        claim_output(out, TRAIN_OUTPUTS, overwrite=overwrite, command="imanip train", resumable=resume)
    dist_utils.barrier()
    module = factory.make_policy(config, bounds, seed, datasets=datasets, **policy_options)
    skills = list(dict.fromkeys(d.skill for d in datasets))
    trainer = build_stage(module, datasets, cfg, balance=balance, keyframe_share=keyframe_share,
                          arrival_radius=arrival_radius, checkpoint=out / "trainer.pt",
                          logger=CSVLogger("train", log_dir=str(out / "logs")))
    t = time.perf_counter()
    from contextlib import nullcontext

    with folder_lock(out) if dist_utils.is_main() else nullcontext():
        result = trainer.fit(resume=resume)
        if dist_utils.is_main():
            save_policy(module, out / "policy.pt", skills=skills, bounds=bounds)
    summary = dict(
        out=str(out), skills=skills, steps=result.steps, final_loss=round(result.final_loss, 4),
        steps_to_plateau=result.steps_to_plateau, seconds=round(time.perf_counter() - t, 1),
        steps_run=result.steps_run,
        steps_per_s=round(result.steps_run / max(result.seconds, 1e-9), 2) if result.steps_run else None,
        trainable_params=sum(p.numel() for p in module.parameters() if p.requires_grad),
        total_params=sum(p.numel() for p in module.parameters()),
    )
    if dist_utils.is_main():
        atomic_write_json(out / "train.json", summary)
    return summary

"""A torchrun target for the distributed tests: one tiny scenario, or one training step.

    torchrun --standalone --nproc-per-node 2 dist_worker.py run OUT [--stop STAGE STEPS] [--resume]
    torchrun --standalone --nproc-per-node 2 dist_worker.py step OUT
"""

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from synthetic_data import synthetic_dataset  # noqa: E402

from imanip import distributed  # noqa: E402
from imanip.continual import ContinualLearner, LearnerConfig, Scenario, preset  # noqa: E402
from imanip.evaluation.offline import offline_evaluator  # noqa: E402
from imanip.objectives.action_loss import KeyframeActionLoss  # noqa: E402
from imanip.training import KeyframeBatches, StageTrainer, TrainConfig  # noqa: E402
from imanip.models.factory import make_policy  # noqa: E402

TINY = dict(voxel_size=16, unet_channels=(8, 16), voxel_feat_dim=8, token_dim=32, proprio_hidden=32, lang_dim=32,
            num_latents=16, latent_dim=32, depth=2, latent_heads=2, latent_dim_head=16, cross_dim_head=16,
            decoder_up_dim=8, decoder_dim=8, head_hidden=32, prompt_length=4, extension_dim=4, autocast=None,
            input_dropout=0.0, attn_dropout=0.0)


def datasets():
    return {f"s{i}": synthetic_dataset(n=8, seed=i, skill=f"s{i}") for i in range(2)}


def run(out: Path, stop, resume: bool) -> None:
    data = datasets()
    cfg = LearnerConfig(train=TrainConfig(steps=4, batch_size=4, warmup_steps=1, checkpoint_every=1, progress=False),
                        stats_batch=4, policy_overrides=TINY)
    learner = ContinualLearner(Scenario.parse("B1-1N1", ["s0", "s1"]), preset("imanip"), data, offline_evaluator(data),
                               out, cfg, log=lambda *_: None)
    doc = learner.run(resume=resume, stop_in_stage=tuple(stop) if stop else None)
    # Each rank's own weights, to check that data parallelism kept the replicas equal.
    digest = [float(p.double().sum()) for p in learner.module.policy.state_dict().values()]
    (out / f"rank{distributed.rank()}.json").write_text(json.dumps(dict(doc=doc, world=distributed.world_size(),
                                                                        digest=digest)))


def step(out: Path) -> None:
    """One SGD step of global batch 4; writes the weights and this rank's local batch indices."""
    torch.manual_seed(0)
    module = make_policy("cpu", seed=0, **TINY)
    sampler = KeyframeBatches.from_datasets([datasets()["s0"]], seed=3)
    cfg = TrainConfig(steps=1, batch_size=4, warmup_steps=0, optimizer="sgd", augment=False, progress=False, seed=3)
    drawn = []
    original = sampler.sampler.sample

    def spy(storage, batch_size):  # the rows this rank's TorchRL sampler draws
        index, info = original(storage, batch_size)
        drawn.extend(index.tolist())
        return index, info

    sampler.sampler.sample = spy
    StageTrainer(module, [KeyframeActionLoss(module)], sampler, cfg).fit(resume=False)
    torch.save(dict(weights=module.policy.state_dict(), drawn=drawn), out / f"step_rank{distributed.rank()}.pt")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("mode", choices=["run", "step"])
    p.add_argument("out")
    p.add_argument("--stop", nargs=2, type=int)
    p.add_argument("--resume", action="store_true")
    args = p.parse_args()
    torch.set_num_threads(1)
    distributed.init_from_env()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.mode == "run":
        run(out, args.stop, args.resume)
    else:
        step(out)
    distributed.barrier()


if __name__ == "__main__":
    main()

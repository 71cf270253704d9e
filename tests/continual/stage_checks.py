"""What the tests of skill-owned parts (heads, adapters) check after a continual stage: outputs
recorded per stage, the old skills' exactness over the stages, and a resumed stage's weights."""

from dataclasses import dataclass

import torch

from imanip.continual.plugins import Plugin
from imanip.data.batches import to_policy_batch

KEYS = (("q", "trans"), ("q", "rot"), ("q", "grip"), ("q", "collision"), "features")
SKILLS = ("s0", "s1", "s2")


def batch_of(module, datasets, skills):
    """Two rows of each of ``skills``, in one batch (a mixed batch, as replay makes them)."""
    cfg = module.policy.config
    parts, texts = [], []
    for s in skills:
        rows = datasets[s].data[:2]
        parts.append(rows)
        texts += datasets[s].instructions_for(rows.get("episode"))
    return to_policy_batch(torch.cat(parts), cfg.scene_bounds, cfg.voxel_size, texts)


def outputs(module, datasets, skills):
    td = batch_of(module, datasets, skills)
    was = module.training
    module.eval()
    with torch.no_grad():
        out = module(td)
    module.train(was)
    return {k: out.get(k).clone() for k in KEYS}


@dataclass
class Record(Plugin):
    """Outputs on one skill's batch and on a mixed batch at the end of every stage."""

    kind = "record"
    mixed: tuple = SKILLS

    def start(self, config):
        self.seen = {}

    def after_training(self, ctx):
        self.seen[ctx.stage.index] = {
            "s0": outputs(ctx.module, ctx.datasets, ("s0",)),
            "mixed": outputs(ctx.module, ctx.datasets, self.mixed),
        }


def assert_old_skills_exact(seen):
    """Over B1-2N1 (``Record`` with every skill in the mixed batch): s0 bit-identical to the base
    after both stages, alone and in a mixed batch; s1 moved by its own stage and left by the next;
    s2 moved by its own."""
    for stage in (1, 2):
        for k in KEYS:
            assert torch.equal(seen[0]["s0"][k], seen[stage]["s0"][k]), (stage, k)
            # s0's rows of a mixed batch too (rows 0-1)
            assert torch.equal(seen[0]["mixed"][k][:2], seen[stage]["mixed"][k][:2]), (stage, k)
    assert not torch.equal(seen[0]["mixed"][("q", "trans")][2:4], seen[1]["mixed"][("q", "trans")][2:4])
    assert all(torch.equal(seen[1]["mixed"][k][2:4], seen[2]["mixed"][k][2:4]) for k in KEYS)
    assert not torch.equal(seen[1]["mixed"][("q", "trans")][4:], seen[2]["mixed"][("q", "trans")][4:])


def resumed_and_uninterrupted(make_learner, tmp_path):
    """State dicts of a run stopped after 2 steps of stage 1 and resumed, and of one that was not."""
    full = make_learner(tmp_path / "full")
    full.run()
    part = make_learner(tmp_path / "part")
    assert part.run(stop_in_stage=(1, 2)) == {"stopped_at": (1, 2)}
    resumed = make_learner(tmp_path / "part")
    resumed.run(resume=True)
    return resumed.module.policy.state_dict(), full.module.policy.state_dict()

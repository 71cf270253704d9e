import pytest
import torch
from model_helpers import make_batch, tiny_config

from imanip.models import VoxelPolicy, VoxelPolicyModule
from imanip.objectives import KeyframeActionLoss
from imanip.objectives.instruction_contrast import InstructionContrastLoss, alternative_instructions

TAP = ["turn left tap", "turn right tap"]


def _module(seed=0):
    torch.manual_seed(seed)
    return VoxelPolicyModule(VoxelPolicy(tiny_config(language_film=True, input_dropout=0.0, attn_dropout=0.0)))


def _pair_batch():
    """One scene twice, asked for either tap, with targets far apart."""
    td = make_batch(batch=1)
    td = torch.cat([td, td.clone()])
    td["instruction"] = list(TAP)
    td["action", "trans_idx"] = torch.tensor([[3, 12, 5], [3, 3, 5]])
    return td


def test_alternatives_are_the_other_instructions_of_the_same_skill():
    alts = alternative_instructions({"turn_tap": TAP + TAP, "close_jar": ["close the red jar", "close the blue jar"],
                                     "push": ["push it"]})
    assert alts["turn left tap"] == ["turn right tap"] and alts["turn right tap"] == ["turn left tap"]
    assert alts["close the red jar"] == ["close the blue jar"]
    assert alts["push it"] == []


def test_the_swapped_forward_scores_the_target_under_the_other_instruction():
    module = _module().eval()
    td = _pair_batch()
    loss = InstructionContrastLoss(module, alternative_instructions({"turn_tap": TAP}))
    with torch.no_grad():
        out = loss(td)
        # the probability it penalises is the one a forward with the instructions swapped gives
        swapped = td.clone()
        swapped["instruction"] = TAP[::-1]
        q = module(swapped)["q", "trans"].reshape(2, -1).softmax(-1)
    idx = td["action", "trans_idx"]
    flat = (idx[:, 0] * 16 + idx[:, 1]) * 16 + idx[:, 2]
    p = q.gather(1, flat[:, None])[:, 0]
    assert torch.allclose(out["contrast_p"], p.mean(), atol=1e-6)
    assert torch.allclose(out["loss_contrast"], -torch.log1p(-p).mean(), atol=1e-5)
    # the batch the action loss reads is left as it was
    assert list(td["instruction"]) == TAP and ("q", "trans") not in td.keys(include_nested=True)


def test_samples_without_an_alternative_are_left_out_and_samples_bounds_the_work():
    module = _module()
    td = _pair_batch()
    only_left = {"turn left tap": ["turn right tap"]}
    calls = []
    module.register_forward_hook(lambda m, args, out: calls.append(out.batch_size[0]))
    InstructionContrastLoss(module, only_left)(td.clone())
    assert calls == [1]
    InstructionContrastLoss(module, alternative_instructions({"turn_tap": TAP}), samples=1)(td.clone())
    assert calls == [1, 1]
    # nothing to contrast: the second forward still runs, weighted 0 (under DDP every rank
    # must run as many forwards as the others)
    td["instruction"] = ["push it", "push it"]
    out = InstructionContrastLoss(module, only_left)(td.clone())
    assert calls == [1, 1, 1] and out["loss_contrast"] == 0 and out["contrast_p"] == 0
    out["loss_contrast"].backward()


def test_training_on_a_pair_with_the_contrast_makes_each_target_depend_on_its_instruction():
    # Only one sample of the pair is trained on (the left tap): without the contrast, nothing
    # stops the policy from sending the tool to that target whatever the instruction says.
    def train(weight):
        module = _module(seed=1)
        td = _pair_batch()[:1]
        losses = [KeyframeActionLoss(module)]
        if weight:
            losses.append(InstructionContrastLoss(module, alternative_instructions({"turn_tap": TAP}), weight=weight))
        opt = torch.optim.Adam(module.parameters(), lr=3e-3)
        for _ in range(60):
            terms = {}
            for loss in losses:
                terms.update(loss(td.clone()).items())
            total = sum(v for k, v in terms.items() if k.startswith("loss_"))
            opt.zero_grad()
            total.backward()
            opt.step()
        module.eval()
        probe = _pair_batch()
        probe["action", "trans_idx"] = torch.tensor([[3, 12, 5], [3, 12, 5]])  # the left tap's target
        with torch.no_grad():
            q = module(probe)["q", "trans"].reshape(2, -1).softmax(-1)
        target = (3 * 16 + 12) * 16 + 5
        return float(q[0, target]), float(q[1, target])

    own_plain, other_plain = train(0.0)
    own, other = train(1.0)
    assert own_plain > 0.5 and own > 0.5  # both fit the demonstrated target
    assert other_plain > 0.3  # asked for the right tap, the plain policy still goes left
    assert other < 0.05 and other < other_plain / 5


def test_the_draws_resume_with_the_trainer_state():
    module = _module()
    alts = alternative_instructions({"close_jar": [f"close the {c} jar" for c in ("red", "blue", "green", "lime")]})
    a = InstructionContrastLoss(module, alts, seed=3)
    texts = ["close the red jar"] * 8
    a._swap(texts)
    state = a.trainer_state()
    first = a._swap(texts)
    b = InstructionContrastLoss(module, alts, seed=99)
    b.load_trainer_state(state)
    assert b._swap(texts) == first
    assert len(set(first[1])) > 1 and "close the red jar" not in first[1]


@pytest.mark.parametrize("kwargs, needle", [
    (dict(weight=-1.0), "weight must be >= 0"),
    (dict(weight=float("nan")), "weight must be >= 0"),
    (dict(samples=0), "samples must be >= 1"),
    (dict(trans_sigma=-1.0), "trans_sigma"),
])
def test_bad_settings_are_named(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        InstructionContrastLoss(_module(), alternative_instructions({"turn_tap": TAP}), **kwargs)


def test_a_single_instruction_everywhere_is_refused():
    with pytest.raises(ValueError, match="nothing to contrast"):
        InstructionContrastLoss(_module(), alternative_instructions({"push": ["push it"]}))


class _Logits(torch.nn.Module):
    """An actor whose translation logits are parameters: the loss's arithmetic, bare."""

    def __init__(self, logits):
        super().__init__()
        self.logits = torch.nn.Parameter(logits)

    def forward(self, td):
        td["q", "trans"] = self.logits.expand(td.batch_size[0], *self.logits.shape[1:])
        return td


def _bare_batch(v=8):
    from tensordict import TensorDict

    td = TensorDict({"obs": {"x": torch.zeros(1, 1)}, "action": {"trans_idx": torch.tensor([[2, 3, 4]])}}, [1])
    td["instruction"] = ["turn left tap"]
    return td


def test_a_fitted_target_still_gets_a_gradient_and_near_misses_count_with_a_gaussian():
    v = 8
    logits = torch.zeros(1, v, v, v)
    logits[0, 2, 3, 4] = 40.0  # p = 1 in float32
    actor = _Logits(logits)
    out = InstructionContrastLoss(actor, alternative_instructions({"turn_tap": TAP}))(_bare_batch())
    assert out["contrast_p"] == 1.0 and torch.isfinite(out["loss_contrast"]) and out["loss_contrast"] > 30
    out["loss_contrast"].backward()
    assert actor.logits.grad[0, 2, 3, 4] > 0.5  # pushed down, not clamped away

    # all the mass one voxel off the target: nothing one-hot, a share with a Gaussian (0.61 at 1 voxel)
    off = torch.full((1, v, v, v), -40.0)
    off[0, 2, 3, 5] = 40.0
    hard = InstructionContrastLoss(_Logits(off), alternative_instructions({"turn_tap": TAP}))(_bare_batch())
    soft = InstructionContrastLoss(_Logits(off), alternative_instructions({"turn_tap": TAP}),
                                   trans_sigma=1.0)(_bare_batch())
    assert hard["contrast_p"] < 1e-6
    assert abs(float(soft["contrast_p"]) - float(torch.exp(torch.tensor(-0.5)))) < 1e-4


def test_contrasted_rows_are_drawn_among_the_eligible_ones():
    loss = InstructionContrastLoss(_Logits(torch.zeros(1, 4, 4, 4)), alternative_instructions({"turn_tap": TAP}),
                                   samples=2, seed=0)
    texts = ["push it", "turn left tap", "push it"] + ["turn right tap"] * 5
    draws = [loss._swap(texts) for _ in range(20)]
    rows = {tuple(r) for r, _ in draws}
    assert all(len(r) == 2 and 0 not in r and 2 not in r for r in rows)
    assert len(rows) > 3  # not always the first eligible rows
    assert all(s == [TAP[1] if texts[i] == TAP[0] else TAP[0] for i in r] for r, s in draws)

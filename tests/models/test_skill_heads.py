"""Per-skill decoders (VoxelPolicy.add_heads): routed by instruction, growth exact, old rows untouched."""

import pytest
import torch
from model_helpers import make_batch, tiny_config

from imanip.models import VoxelPolicy, VoxelPolicyModule

HEADS = [("q", "trans"), ("q", "rot"), ("q", "grip"), ("q", "collision"), "features"]
NEW = {"push": ["push the red button"]}


def _outputs(module, td):
    with torch.no_grad():
        out = module(td.clone())
    return {k: out[k].clone() for k in HEADS}


def test_adding_a_head_leaves_outputs_bit_identical_and_is_routed_by_instruction():
    torch.manual_seed(0)
    module = VoxelPolicyModule(VoxelPolicy(tiny_config())).eval()
    td = make_batch(batch=4)  # instructions: cube, drawer, red button, stack
    ref = _outputs(module, td)
    module.policy.add_heads(NEW)
    assert module.policy.route(list(td["instruction"])) == ["", "", "push", ""]
    after = _outputs(module, td)
    for k in HEADS:
        assert torch.equal(ref[k], after[k]), k
    # Changing the head changes only its own row.
    with torch.no_grad():
        for p in module.policy.heads["push"].parameters():
            p.add_(0.1)
    moved = _outputs(module, td)
    for k in HEADS:
        same = [torch.equal(ref[k][i], moved[k][i]) for i in range(4)]
        assert same == [True, True, False, True], (k, same)


def test_a_mixed_batch_decodes_each_row_as_alone():
    torch.manual_seed(1)
    module = VoxelPolicyModule(VoxelPolicy(tiny_config())).eval()
    module.policy.add_heads(NEW)
    with torch.no_grad():
        for p in module.policy.heads["push"].parameters():
            p.mul_(1.5)
    td = make_batch(batch=4)
    together = _outputs(module, td)
    for i in range(4):
        alone = _outputs(module, td[i:i + 1])
        for k in HEADS:
            torch.testing.assert_close(together[k][i:i + 1], alone[k], rtol=1e-5, atol=1e-5)


def test_heads_have_their_groups_replay_into_a_loadable_model_and_bad_requests_are_named():
    a = VoxelPolicy(tiny_config())
    a.add_heads(NEW)
    groups = a.parameter_groups()
    assert groups["heads"] and not groups["heads_old"]
    a.add_heads({"stack": ["stack blocks"]})
    groups = a.parameter_groups()
    assert {n.split(".")[1] for n, _ in groups["heads"]} == {"stack"}
    assert {n.split(".")[1] for n, _ in groups["heads_old"]} == {"push"}
    a.freeze(["decoder", "heads_old"])
    assert all(not p.requires_grad for _, p in groups["heads_old"] + groups["decoder"])
    assert all(p.requires_grad for _, p in groups["heads"])
    b = VoxelPolicy(tiny_config())
    b.replay_growth(a.growth_log)
    b.load_state_dict(a.state_dict())
    assert b.route(["stack blocks", "push the red button", "other"]) == ["stack", "push", ""]
    with pytest.raises(ValueError, match="already have heads"):
        a.add_heads(NEW)
    with pytest.raises(ValueError, match="already routes to 'push'"):
        a.add_heads({"other": ["push the red button"]})
    with pytest.raises(ValueError, match="no instructions"):
        a.add_heads({"empty": []})


def _grown_exactly(seed, parts):
    """A module, a batch and its outputs before ``NEW`` got heads with ``parts``; the outputs
    after growth are checked equal to the last bit."""
    torch.manual_seed(seed)
    module = VoxelPolicyModule(VoxelPolicy(tiny_config())).eval()
    td = make_batch(batch=4)
    ref = _outputs(module, td)
    module.policy.add_heads(NEW, parts=parts)
    after = _outputs(module, td)
    for k in HEADS:
        assert torch.equal(ref[k], after[k]), k
    return module, td, ref


def _moves_only_its_row(module, td, ref, part, delta):
    """Shift the skill's copy of ``part``: only its row (the third) may change."""
    with torch.no_grad():
        for p in module.policy.encoder_heads["push"][part].parameters():
            p.add_(delta)
    moved = _outputs(module, td)
    for k in HEADS:
        assert [torch.equal(ref[k][i], moved[k][i]) for i in range(4)] == [True, True, False, True], k
    return moved


def test_encoder_heads_are_exact_at_growth_touch_only_their_rows_and_replay():
    module, td, ref = _grown_exactly(2, ("decoder", "encoder"))
    groups = module.policy.parameter_groups()
    assert {n.split(".")[0] for n, _ in groups["heads"]} == {"heads", "encoder_heads"}
    # the skill's own UNet moves its row only, and the shared encoder keeps every other row
    moved = _moves_only_its_row(module, td, ref, "voxel_encoder", 0.05)
    for i in range(4):
        alone = _outputs(module, td[i:i + 1])
        torch.testing.assert_close(moved[("q", "trans")][i:i + 1], alone[("q", "trans")], rtol=1e-5, atol=1e-5)
    rebuilt = VoxelPolicy(tiny_config())
    rebuilt.replay_growth(module.policy.growth_log)
    rebuilt.load_state_dict(module.policy.state_dict())
    assert set(rebuilt.encoder_heads) == {"push"}
    with pytest.raises(ValueError, match="parts must include .decoder."):
        rebuilt.add_heads({"stack": ["stack blocks"]}, parts=("encoder",))


def test_a_language_head_learns_words_for_its_skill_alone():
    module, td, ref = _grown_exactly(3, ("decoder", "language"))
    assert "voxel_encoder" not in module.policy.encoder_heads["push"]
    _moves_only_its_row(module, td, ref, "language_encoder", 0.2)


def test_a_film_head_conditions_its_encoder_copy_on_the_instruction_alone():
    module, td, ref = _grown_exactly(4, ("decoder", "encoder", "film"))
    policy = module.policy
    assert policy.voxel_encoder.film is None and policy.encoder_heads["push"]["voxel_encoder"].film is not None
    # once its FiLM layers are trained, the copy's features depend on the words: two instructions
    # of the skill on one observation give different outputs, and only its row moves
    with torch.no_grad():
        for film in policy.encoder_heads["push"]["voxel_encoder"].film:
            film.proj.weight.normal_(0.0, 0.5)
    moved = _outputs(module, td)
    for k in HEADS:
        assert [torch.equal(ref[k][i], moved[k][i]) for i in range(4)] == [True, True, False, True], k
    policy._routes["push the blue button"] = "push"  # a second instruction of the skill, same head
    row = td[2:3].clone()
    other = row.clone()
    other["instruction"] = ["push the blue button"]
    # The encoder copy's own features, which read the instruction through FiLM alone (the
    # outputs differ for two instructions anyway, through the shared word embeddings):
    # different under trained FiLM layers, identical once they are zeroed again.
    import copy

    def copy_features(m, td):
        seen = []
        hook = m.policy.encoder_heads["push"]["voxel_encoder"].register_forward_hook(lambda *a: seen.append(a[2]))
        try:
            _outputs(m, td)
        finally:
            hook.remove()
        return seen[0]

    assert not torch.equal(copy_features(module, row), copy_features(module, other))
    zeroed = copy.deepcopy(module)
    with torch.no_grad():
        for film in zeroed.policy.encoder_heads["push"]["voxel_encoder"].film:
            for p in film.parameters():
                p.zero_()
    assert torch.equal(copy_features(zeroed, row), copy_features(zeroed, other))
    rebuilt = VoxelPolicy(tiny_config())
    rebuilt.replay_growth(policy.growth_log)
    rebuilt.load_state_dict(policy.state_dict())
    assert rebuilt.encoder_heads["push"]["voxel_encoder"].film is not None
    with pytest.raises(ValueError, match="needs 'encoder'"):
        rebuilt.add_heads({"stack": ["stack blocks"]}, parts=("decoder", "film"))
    filmed = VoxelPolicy(tiny_config(encoder_film=True))
    with pytest.raises(ValueError, match="already reads the instruction"):
        filmed.add_heads(NEW, parts=("decoder", "encoder", "film"))

import pytest
import torch
from imanip.objectives.action_loss import KeyframeActionLoss
from imanip.training import KeyframeBatches, StageTrainer, TrainConfig, load_policy, save_policy, steps_to_plateau
from imanip.models.factory import make_policy
from synthetic_data import synthetic_dataset as _synthetic_dataset


def _trainer(tmp_path, steps=6, name="ckpt.pt", seed=0):
    torch.manual_seed(0)
    module = make_policy("cpu", seed=0)
    cfg = TrainConfig(steps=steps, batch_size=2, seed=seed, checkpoint_every=2, warmup_steps=2, progress=False)
    return StageTrainer(module, [KeyframeActionLoss(module)], KeyframeBatches.from_datasets([_synthetic_dataset()], seed=seed), cfg,
                        checkpoint=tmp_path / name)


@pytest.mark.slow
def test_resume_mid_stage_reaches_the_same_weights(tmp_path):
    full = _trainer(tmp_path, name="full.pt")
    full.fit(resume=False)
    part = _trainer(tmp_path, name="part.pt")
    part.fit(resume=False, stop_after=3)  # "killed" after 3 steps (6 steps: a checkpoint every step)
    resumed = _trainer(tmp_path, name="part.pt")
    assert resumed.try_resume() and resumed.step == 3
    resumed.fit(resume=False)
    a = full.module.policy.state_dict()
    b = resumed.module.policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a), "resumed training diverged"
    assert full.history == resumed.history


def test_policy_checkpoint_round_trip_after_growth(tmp_path):
    module = make_policy("cpu", seed=0)
    module.add_prompts(["a"])
    module.extend(8)
    save_policy(module, tmp_path / "p.pt", skills=["a"])
    loaded, ckpt = load_policy(tmp_path / "p.pt")
    assert ckpt["skills"] == ["a"]
    sd = module.policy.state_dict()
    assert all(torch.equal(v, loaded.policy.state_dict()[k]) for k, v in sd.items())


def test_make_policy_reads_a_policy_file_and_refuses_settings_beside_it(tmp_path):
    module = make_policy("cpu", seed=0)
    module.add_prompts(["a"])
    save_policy(module, tmp_path / "p.pt", skills=["a"])
    again = make_policy(path=tmp_path / "p.pt")
    sd = module.policy.state_dict()
    assert all(torch.equal(v, again.policy.state_dict()[k]) for k, v in sd.items())
    with pytest.raises(ValueError, match=r"holds its own policy.*\['seed', 'latent_dim'\]"):
        make_policy(seed=3, path=tmp_path / "p.pt", latent_dim=64)


def test_plateau_detection():
    h = [10 - i for i in range(100)] + [0.5] * 200
    assert 95 <= steps_to_plateau(h) <= 160
    assert steps_to_plateau([1.0] * 10) == 10


def test_bad_config_is_named():
    import pytest

    with pytest.raises(ValueError, match="optimizer"):
        TrainConfig(optimizer="lion")


def test_keyframe_balance_evens_out_skills_and_keyframe_indices():
    import pytest

    skewed = _synthetic_dataset(n=40, skill="a")
    skewed.data["keyframe_idx"] = torch.tensor([0] * 30 + [1] * 8 + [2] * 2)
    small = _synthetic_dataset(n=4, skill="b")
    sampler = KeyframeBatches.from_datasets([skewed, small], seed=0)
    batch = sampler.sample(6000)
    by_skill = torch.bincount(batch["skill_id"], minlength=2).double() / 6000
    assert torch.allclose(by_skill, torch.tensor([0.5, 0.5], dtype=torch.float64), atol=0.03)
    kf = batch["keyframe_idx"][batch["skill_id"] == 0]
    share = torch.bincount(kf, minlength=3).double() / len(kf)
    assert torch.allclose(share, torch.full((3,), 1 / 3, dtype=torch.float64), atol=0.03)
    uniform = KeyframeBatches.from_datasets([skewed, small], seed=0, balance="uniform").sample(6000)
    assert (uniform["skill_id"] == 0).double().mean() > 0.85
    with pytest.raises(ValueError, match="balance"):
        KeyframeBatches.from_datasets([skewed], balance="episode")


def test_keyframe_share_puts_that_share_of_each_group_on_keyframe_observations():
    import pytest

    ds = _synthetic_dataset(n=40, skill="a")
    ds.data["keyframe_idx"] = torch.tensor([0] * 30 + [1] * 8 + [2] * 2)
    # Group 0: 2 keyframe observations of 30; group 1: 1 of 8; group 2: only keyframe observations.
    at_key = torch.zeros(40, dtype=torch.bool)
    at_key[[0, 15, 30, 38, 39]] = True
    ds.data["is_keyframe_obs"] = at_key
    batch = KeyframeBatches.from_datasets([ds], seed=0, keyframe_share=0.5).sample(9000)
    kf, hit = batch["keyframe_idx"], batch["is_keyframe_obs"].bool()
    for group, expected in ((0, 0.5), (1, 0.5), (2, 1.0)):
        assert hit[kf == group].double().mean().item() == pytest.approx(expected, abs=0.04)
    # The groups themselves stay equally drawn.
    assert torch.allclose(torch.bincount(kf, minlength=3).double() / 9000,
                          torch.full((3,), 1 / 3, dtype=torch.float64), atol=0.03)
    with pytest.raises(ValueError, match="keyframe_share"):
        KeyframeBatches.from_datasets([ds], keyframe_share=1.5)
    with pytest.raises(ValueError, match="keyframe_share"):
        KeyframeBatches.from_datasets([ds], balance="uniform", keyframe_share=0.5)


class _CountingLoss(torch.nn.Module):
    """A loss term with state of its own (as the instruction contrast's random stream)."""

    def __init__(self):
        super().__init__()
        self.calls = 0

    def forward(self, td):
        from tensordict import TensorDict

        self.calls += 1
        return TensorDict({"loss_counting": torch.zeros(())}, [])

    def trainer_state(self):
        return {"calls": self.calls}

    def load_trainer_state(self, state):
        self.calls = state["calls"]


def test_a_resumed_trainer_restores_its_losses_state(tmp_path):
    def trainer():
        torch.manual_seed(0)
        module = make_policy("cpu", seed=0)
        cfg = TrainConfig(steps=4, batch_size=1, checkpoint_every=2, warmup_steps=1, progress=False)
        return StageTrainer(module, [KeyframeActionLoss(module), _CountingLoss()],
                            KeyframeBatches.from_datasets([_synthetic_dataset()]), cfg, checkpoint=tmp_path / "c.pt")

    first = trainer()
    first.fit(resume=False, stop_after=2)
    assert first.losses[1].calls == 2
    again = trainer()
    assert again.try_resume() and again.losses[1].calls == 2


@pytest.mark.parametrize("field, value, message", [
    ("lr", 0.0, "lr must be > 0"), ("min_lr_fraction", 1.5, r"min_lr_fraction in \[0, 1\]"),
    ("grad_clip", 0.0, "grad_clip must be > 0 or None"), ("warmup_steps", -1, "warmup_steps must be >= 0"),
    ("translation_fraction", -0.1, "translation_fraction and max_yaw_deg must be >= 0"),
    ("log_every", 0, "log_every must be >= 1"),
])
def test_the_train_config_checks_each_field_it_owns(field, value, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(**{field: value})


def test_adam_on_cpu_takes_the_fused_kernel_and_trains_as_the_loop_does(tmp_path, monkeypatch):
    fused = _trainer(tmp_path, steps=3, name="fused.pt")
    assert fused.optimizer.param_groups[0].get("fused") is True
    fused.fit(resume=False)
    monkeypatch.setattr(StageTrainer, "_fused", lambda self: {})
    loop = _trainer(tmp_path, steps=3, name="loop.pt")
    assert not loop.optimizer.param_groups[0].get("fused")
    loop.fit(resume=False)
    a, b = fused.module.policy.state_dict(), loop.module.policy.state_dict()
    assert all(torch.allclose(a[k].float(), b[k].float(), atol=1e-5) for k in a)


def test_a_resumed_trainer_keeps_its_own_adam_kernel_whatever_the_checkpoint_used(tmp_path, monkeypatch):
    fused_built = _trainer(tmp_path, steps=4, name="loop.pt")
    fused_built.fit(resume=False, stop_after=2)
    assert fused_built.optimizer.param_groups[0].get("fused") is True  # written by a fused trainer
    monkeypatch.setattr(StageTrainer, "_fused", lambda self: {})  # resumed where the kernel is missing
    resumed = _trainer(tmp_path, steps=4, name="loop.pt")
    assert resumed.try_resume() and resumed.step == 2
    assert not resumed.optimizer.param_groups[0].get("fused")
    resumed.fit(resume=False)
    assert resumed.step == 4 and all(torch.isfinite(p).all() for p in resumed.module.policy.parameters())

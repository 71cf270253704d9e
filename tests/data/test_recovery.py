import numpy as np
import pytest
import torch

from imanip.data.recovery import RECOVERY_KEY, SHORT_TOLERANCE, RecoveryConfig, random_offset


def test_offsets_lie_in_the_configured_shell():
    rng = np.random.default_rng(0)
    offsets = np.stack([random_offset(rng, 0.035, 0.07) for _ in range(2000)])
    norms = np.linalg.norm(offsets, axis=1)
    assert norms.min() >= 0.035 and norms.max() <= 0.07
    # no preferred direction: every axis is crossed both ways about equally
    assert np.all(np.abs((offsets > 0).mean(axis=0) - 0.5) < 0.05)


@pytest.mark.parametrize("kwargs, match", [
    (dict(per_keyframe=0), "per_keyframe"),
    (dict(per_keyframe=1.5), "per_keyframe"),
    (dict(min_offset=0.05, max_offset=0.04), "min_offset"),
    (dict(min_offset=0.0), "min_offset"),
    (dict(max_scene_motion=0.0), "max_scene_motion"),
])
def test_config_refuses_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RecoveryConfig(**kwargs)


def test_datasets_recorded_before_recovery_read_as_demo_samples_only(tmp_path):
    from synthetic_data import synthetic_dataset

    ds = synthetic_dataset(n=12)
    ds.data = ds.data.exclude(RECOVERY_KEY)
    ds.save(tmp_path / "old")
    loaded = type(ds).load(tmp_path / "old")
    assert not loaded.data[RECOVERY_KEY].any() and len(loaded) == len(ds)
    assert loaded.without_recovery() is loaded
    # an in-memory TensorDict without the column is read the same way, and left untouched
    given = ds.data.clone()
    built = type(ds)(given, ds.meta)
    assert RECOVERY_KEY not in given.keys() and not built.data[RECOVERY_KEY].any()


def test_without_recovery_keeps_the_demo_rows():
    from synthetic_data import synthetic_dataset

    ds = synthetic_dataset(n=12)
    flags = torch.zeros(len(ds), dtype=torch.bool)
    flags[::3] = True
    ds.data.set(RECOVERY_KEY, flags)
    kept = ds.without_recovery()
    assert len(kept) == int((~flags).sum())
    assert torch.equal(kept.data["action", "position"], ds.data["action", "position"][~flags])


@pytest.mark.sim
def test_recorded_recovery_states_are_off_their_keyframe_and_labelled_with_it(simulator):
    from imanip.data.recording import record_skill
    from imanip.observation import timestep_feature

    config = RecoveryConfig(per_keyframe=2)
    plain, plain_meta, _ = record_skill("turn_tap", 1, seed=0, augment_every=0)
    samples, meta, stats = record_skill("turn_tap", 1, seed=0, augment_every=0, recovery=config)
    flags = samples[RECOVERY_KEY]
    demo, rec = samples[~flags], samples[flags]
    # the demo's own samples are those of a recording without recovery, stored first
    assert not plain[RECOVERY_KEY].any() and plain_meta["recovery"] is None
    assert torch.equal(samples[: len(plain)][RECOVERY_KEY], torch.zeros(len(plain), dtype=torch.bool))
    assert torch.equal(demo["action", "position"], plain["action", "position"])
    assert torch.equal(demo["obs", "rgb"], plain["obs", "rgb"])
    # every detour is accounted for, and some of them survive on this skill
    keyframes = len(meta["keyframes"][0])
    assert sum(stats.detours.values()) == 2 * keyframes
    assert meta["recovery"]["samples"] == stats.detours.get("ok", 0) == len(rec) > 0
    assert meta["recovery"]["per_keyframe"] == 2
    for row in rec:
        j = int(row["keyframe_idx"])
        own = demo[demo["keyframe_idx"] == j][0]
        # labelled with the keyframe the expert meant ...
        for key in ("position", "quaternion", "trans_idx", "rot_idx", "grip", "collision"):
            assert torch.equal(row["action", key], own["action", key]), key
        # ... from a tool pose a miss away from it, after one more keyframe has passed
        tool, target = row["obs", "low_dim"][3:6], row["action", "position"]
        assert config.min_offset - SHORT_TOLERANCE <= float((tool - target).norm()) <= config.max_offset + 0.01
        assert row["obs", "low_dim"][-1] == pytest.approx(timestep_feature(j + 1, meta["max_keyframes"]))
        assert row["obs", "low_dim"][0] == own["obs", "low_dim"][0]  # the gripper has not acted yet
        assert not bool(row["is_keyframe_obs"])
        # a rendered state of its own, not a copy of the demo's
        assert not torch.equal(row["obs", "depth"], own["obs", "depth"])

import pytest
import torch

from imanip.data.batches import KeyframeBatches
from imanip.data.sampling import KeyframeSampler
from synthetic_data import synthetic_dataset


def _arrival_dataset():
    """One keyframe index, 10 frames: a keyframe observation far from the target, four frames
    on the way (5-20 cm away) and five that already stand at the target (0-2 cm)."""
    ds = synthetic_dataset(n=10, skill="a")
    ds.data["keyframe_idx"] = torch.zeros(10, dtype=torch.long)
    at_key = torch.zeros(10, dtype=torch.bool)
    at_key[0] = True
    ds.data["is_keyframe_obs"] = at_key
    target = ds.data["action", "position"]
    offsets = torch.tensor([0.30, 0.20, 0.15, 0.10, 0.05, 0.02, 0.01, 0.005, 0.0, 0.0])
    tool = target.clone()
    tool[:, 0] += offsets
    ds.data["obs", "low_dim"][:, 3:6] = tool
    return ds


def test_arrival_radius_never_draws_frames_that_stand_at_their_target():
    ds = _arrival_dataset()
    batch = KeyframeBatches.from_datasets([ds], seed=0, arrival_radius=0.03).sample(4000)
    drawn = torch.bincount(_row_of(ds, batch), minlength=10)
    assert drawn[5:].sum() == 0, f"frames within 3 cm of their target were drawn: {drawn.tolist()}"
    assert (drawn[:5] > 0).all(), f"frames on the way were left out: {drawn.tolist()}"
    # Without the option every frame is drawn.
    plain = KeyframeBatches.from_datasets([ds], seed=0).sample(4000)
    assert (torch.bincount(_row_of(ds, plain), minlength=10) > 0).all()


def test_arrival_radius_keeps_keyframe_observations_and_the_keyframe_share():
    ds = _arrival_dataset()
    # The keyframe observation itself stands at its target (a gripper toggle in place): kept.
    ds.data["obs", "low_dim"][0, 3:6] = ds.data["action", "position"][0]
    batch = KeyframeBatches.from_datasets([ds], seed=0, keyframe_share=0.5, arrival_radius=0.03).sample(6000)
    rows = _row_of(ds, batch)
    assert (rows == 0).double().mean().item() == pytest.approx(0.5, abs=0.03)
    assert not ((rows >= 5) & (rows != 0)).any()


def test_arrival_radius_is_validated_and_needs_its_columns():
    with pytest.raises(ValueError, match="arrival_radius"):
        KeyframeSampler(arrival_radius=0.0)
    ds = synthetic_dataset(n=4)
    with pytest.raises(KeyError, match="is_keyframe_obs.*arrival_radius"):
        KeyframeBatches.from_datasets([ds], arrival_radius=0.03).sample(2)


def _row_of(ds, batch):
    """Which of the dataset's rows each drawn sample is (the tool position is unique per row)."""
    tool = ds.data["obs", "low_dim"][:, 3:6]
    drawn = batch["obs", "low_dim"][:, 3:6]
    return torch.cdist(drawn, tool).argmin(dim=1)

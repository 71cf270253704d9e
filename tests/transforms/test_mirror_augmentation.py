"""The left-to-right reflection of a batch: geometry, words, and the samples left alone."""

import pytest
import torch
from model_helpers import BOUNDS, random_cloud
from tensordict import NonTensorStack, TensorDict

from imanip.models import normalize_quaternion, point_to_voxel_index, quaternion_to_bins, quaternion_to_matrix
from imanip.models.rotation import quaternion_to_euler_xyz
from imanip.transforms.mirror import MirrorAugmentation, mirror_quaternion, nearer_twin, swap_words

V = 32
M = torch.diag(torch.tensor([1.0, -1.0, 1.0]))


def _batch(b=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    points, colors = random_cloud(b, 128, g)
    lo, hi = torch.tensor(BOUNDS[:3]), torch.tensor(BOUNDS[3:])
    position = lo + (0.15 + 0.7 * torch.rand(b, 3, generator=g)) * (hi - lo)
    quaternion = normalize_quaternion(torch.randn(b, 4, generator=g))
    points[:, 0] = position  # a point on the target
    low_dim = torch.rand(b, 7, generator=g)
    td = TensorDict({
        "obs": {"points": points, "colors": colors, "low_dim": low_dim},
        "action": {"position": position, "quaternion": quaternion,
                   "trans_idx": point_to_voxel_index(position, BOUNDS, V), "rot_idx": quaternion_to_bins(quaternion)},
    }, batch_size=[b])
    td["instruction"] = NonTensorStack.from_list([("turn left tap" if i % 2 else "turn right tap") for i in range(b)])
    return td


def test_the_reflected_orientation_is_m_r_m():
    q = normalize_quaternion(torch.randn(64, 4, generator=torch.Generator().manual_seed(1)))
    r, r_mirrored = quaternion_to_matrix(q), quaternion_to_matrix(mirror_quaternion(q))
    assert torch.allclose(r_mirrored, M @ r @ M, atol=1e-5)
    assert torch.allclose(torch.linalg.det(r_mirrored), torch.ones(64), atol=1e-5)  # a rotation, not a reflection
    # in the bins' Euler angles: roll and yaw change sign, pitch stays
    e, e_mirrored = quaternion_to_euler_xyz(q), quaternion_to_euler_xyz(mirror_quaternion(q))
    wrap = lambda a: torch.atan2(torch.sin(a), torch.cos(a))  # noqa: E731
    assert torch.allclose(wrap(e_mirrored - e * torch.tensor([-1.0, 1.0, -1.0])), torch.zeros_like(e), atol=1e-4)


def _down(yaw_deg):
    """The tool pointing down (its z axis along -z), turned by ``yaw_deg`` about the world z."""
    half = torch.deg2rad(torch.tensor(yaw_deg)) / 2
    yaw = torch.stack([torch.cos(half), torch.zeros(()), torch.zeros(()), torch.sin(half)])
    from imanip.models.rotation import quaternion_multiply

    return quaternion_multiply(yaw, torch.tensor([0.0, 1.0, 0.0, 0.0]))


def test_the_reflected_grasp_keeps_the_experts_half_circle_of_yaws():
    # an expert grasping at yaw 100 (its convention: 90..180); the reflected grasp is the
    # same gripper at -100 or, half a turn about its approach axis, at 80: the latter is kept
    q = _down(100.0)[None]
    reflected = mirror_quaternion(q)
    kept = nearer_twin(reflected, q)
    r = quaternion_to_matrix(kept)[0]
    assert torch.allclose(r[:, 2], torch.tensor([0.0, 0.0, -1.0]), atol=1e-5)  # still pointing down
    assert torch.allclose(r, quaternion_to_matrix(_down(80.0)[None])[0], atol=1e-5)
    # the fingers span the reflected line either way: the two differ by the half turn only
    twin = quaternion_to_matrix(reflected)[0]
    assert torch.allclose(r[:, 1], -twin[:, 1], atol=1e-5) and torch.allclose(r[:, 2], twin[:, 2], atol=1e-5)
    assert torch.allclose(nearer_twin(q, q), q)


def test_words_that_name_a_side_swap_and_no_others():
    assert swap_words("turn left tap") == "turn right tap"
    assert swap_words("turn right tap") == "turn left tap"
    assert swap_words("Left of the leftover, right-hand") == "right of the leftover, left-hand"
    assert swap_words("take the steak off the grill") == "take the steak off the grill"
    assert swap_words("open the top drawer", [("top", "bottom")]) == "open the bottom drawer"


def test_every_sample_reflected_moves_points_target_hand_and_words_together():
    td = _batch()
    plane = (BOUNDS[1] + BOUNDS[4]) / 2
    out = MirrorAugmentation(BOUNDS, V, probability=1.0, low_dim_position=(3, 6))(td)
    pts, new_pts = td["obs", "points"], out["obs", "points"]
    assert torch.allclose(new_pts[..., 1], 2 * plane - pts[..., 1]) and torch.equal(new_pts[..., ::2], pts[..., ::2])
    pos = out["action", "position"]
    assert torch.allclose(pos[:, 1], 2 * plane - td["action", "position"][:, 1])
    assert torch.allclose(new_pts[:, 0], pos)  # the point on the target is still on it
    assert torch.equal(out["action", "trans_idx"], point_to_voxel_index(pos, BOUNDS, V))
    assert torch.equal(out["action", "rot_idx"], quaternion_to_bins(out["action", "quaternion"]))
    low, new_low = td["obs", "low_dim"], out["obs", "low_dim"]
    assert torch.allclose(new_low[:, 4], 2 * plane - low[:, 4])
    assert torch.equal(new_low[:, [0, 1, 2, 3, 5, 6]], low[:, [0, 1, 2, 3, 5, 6]])
    assert out["instruction"].tolist()[:2] == ["turn left tap", "turn right tap"]
    # a reflection is its own inverse
    back = MirrorAugmentation(BOUNDS, V, probability=1.0, low_dim_position=(3, 6))(out)
    assert torch.allclose(back["obs", "points"], pts, atol=1e-6)
    assert torch.equal(back["action", "rot_idx"], td["action", "rot_idx"])
    assert back["instruction"].tolist() == td["instruction"].tolist()
    # the input batch is left as it was
    assert td["instruction"].tolist()[0] == "turn right tap" and torch.equal(td["obs", "points"], pts)


def test_a_share_of_the_samples_is_reflected_the_rest_kept_exactly():
    td = _batch(b=400)
    out = MirrorAugmentation(BOUNDS, V, probability=0.5, generator=torch.Generator().manual_seed(0))(td)
    moved = ~torch.isclose(out["action", "position"][:, 1], td["action", "position"][:, 1])
    assert 150 < int(moved.sum()) < 250
    kept = ~moved
    for key in (("obs", "points"), ("action", "rot_idx"), ("action", "trans_idx"), ("obs", "low_dim")):
        assert torch.equal(out[key][kept], td[key][kept])
    texts, new_texts = td["instruction"].tolist(), out["instruction"].tolist()
    assert all((a != b) == bool(m) for a, b, m in zip(texts, new_texts, moved))
    again = MirrorAugmentation(BOUNDS, V, probability=0.5, generator=torch.Generator().manual_seed(0))(td)
    assert torch.equal(again["obs", "points"], out["obs", "points"])
    assert torch.equal(MirrorAugmentation(BOUNDS, V, probability=0.0)(td)["obs", "points"], td["obs", "points"])


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="probability must lie in"):
        MirrorAugmentation(BOUNDS, V, probability=1.5)
    with pytest.raises(ValueError, match="symmetry_axis must be a non-zero 3-vector"):
        MirrorAugmentation(BOUNDS, V, symmetry_axis=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="low_dim_position must span 3"):
        MirrorAugmentation(BOUNDS, V, low_dim_position=(0, 2))
    with pytest.raises(ValueError, match="missing key"):
        MirrorAugmentation(BOUNDS, V, probability=1.0)(TensorDict({}, batch_size=[2]))

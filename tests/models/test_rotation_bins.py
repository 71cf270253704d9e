import numpy as np
import pytest
import torch

from imanip.models import (
    bins_to_quaternion,
    normalize_quaternion,
    quaternion_geodesic_deg,
    quaternion_to_bins,
    quaternion_to_euler_xyz,
)
from imanip.models.rotation import euler_xyz_to_quaternion, max_bin_roundtrip_error_deg


def random_quaternions(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return normalize_quaternion(torch.randn(n, 4, generator=g, dtype=torch.float64))


def test_euler_matches_scipy_extrinsic_xyz():
    from scipy.spatial.transform import Rotation

    q = random_quaternions(500)
    ours = torch.rad2deg(quaternion_to_euler_xyz(q)).numpy()
    xyzw = np.roll(q.numpy(), -1, axis=-1)
    theirs = Rotation.from_quat(xyzw).as_euler("xyz", degrees=True)
    np.testing.assert_allclose(ours, theirs, atol=1e-6)


def test_quaternion_bins_quaternion_within_bound():
    q = random_quaternions(4000, seed=1).float()
    bins = quaternion_to_bins(q)
    assert bins.dtype == torch.int64 and bins.min() >= 0 and bins.max() < 72
    err = quaternion_geodesic_deg(bins_to_quaternion(bins), q)
    assert err.max() <= max_bin_roundtrip_error_deg() + 1e-3
    beta = torch.rad2deg(quaternion_to_euler_xyz(q)[:, 1]).abs()
    assert err[beta <= 30].max() <= 5.0 + 1e-3
    assert err.mean() < 3.0


def test_bins_quaternion_bins_is_identity_off_gimbal_lock():
    g = torch.Generator().manual_seed(2)
    bins = torch.stack(
        [
            torch.randint(0, 72, (3000,), generator=g),
            torch.randint(19, 54, (3000,), generator=g),  # beta strictly inside (-90, 90)
            torch.randint(0, 72, (3000,), generator=g),
        ],
        dim=-1,
    )
    assert torch.equal(quaternion_to_bins(bins_to_quaternion(bins)), bins)


def test_sign_and_scale_do_not_matter():
    q = random_quaternions(200, seed=3).float()
    assert torch.equal(quaternion_to_bins(q), quaternion_to_bins(-3.0 * q))
    assert (normalize_quaternion(-q)[:, 0] >= 0).all()
    assert (bins_to_quaternion(quaternion_to_bins(q))[:, 0] >= 0).all()


def test_identity_and_wrap():
    identity = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    assert quaternion_to_bins(identity).tolist() == [[36, 36, 36]]
    # alpha just below +180 degrees rounds to bin 72, which wraps to 0.
    almost_half_turn = euler_xyz_to_quaternion(torch.deg2rad(torch.tensor([[179.0, 0.0, 0.0]])))
    assert quaternion_to_bins(almost_half_turn).tolist() == [[0, 36, 36]]


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        quaternion_to_bins(torch.zeros(3, 3))
    with pytest.raises(ValueError, match="bins"):
        bins_to_quaternion(torch.zeros(3, 4, dtype=torch.int64))

"""Rotations for the policy: PerAct's 5-degree Euler bins, in batched torch.

Quaternions are ``(w, x, y, z)`` as in SAPIEN and ManiSkill, and are sign-normalised to
``w >= 0`` (q and -q are one rotation). Euler angles are extrinsic x-y-z (SciPy's
``"xyz"``): ``R = Rz(gamma) @ Ry(beta) @ Rx(alpha)``, with beta in [-90, 90] degrees.

Discretisation, as PerAct: degrees + 180, divided by the resolution, rounded, and the
top bin (360 degrees) wrapped to 0, giving ``360 / resolution`` bins per axis (72 at
5 degrees). A bin decodes to its centre, ``bin * resolution - 180``.

Round-trip error: each angle is off by at most half a bin (2.5 degrees), so the
geodesic error is at most ``2.5 * sqrt(3 + 2 |sin beta|)`` degrees: 5.0 for
``|beta| <= 30`` degrees, up to 5.6 near gimbal lock, where the x and z errors act
about nearly the same axis.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

DEFAULT_RESOLUTION = 5.0


def _check_quat(q: Tensor, name: str = "quaternion") -> None:
    if q.shape[-1:] != (4,):
        raise ValueError(f"{name}: expected (..., 4) wxyz, got {tuple(q.shape)}")


def normalize_quaternion(q: Tensor) -> Tensor:
    """Unit length and ``w >= 0``."""
    _check_quat(q)
    q = q / q.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    return torch.where(q[..., :1] < 0, -q, q)


def quaternion_multiply(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product ``a * b`` (apply b, then a), wxyz."""
    _check_quat(a, "a")
    _check_quat(b, "b")
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quaternion_to_matrix(q: Tensor) -> Tensor:
    """(..., 4) wxyz -> (..., 3, 3)."""
    _check_quat(q)
    q = q / q.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    w, x, y, z = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)


def axis_angle_to_quaternion(axis: Tensor, angle: Tensor) -> Tensor:
    """Unit axis (..., 3) and angle (...) in radians -> wxyz."""
    axis = axis / axis.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    half = angle.unsqueeze(-1) / 2
    return torch.cat([torch.cos(half), torch.sin(half) * axis], dim=-1)


def yaw_quaternion(angle: Tensor) -> Tensor:
    """Rotation about world z by ``angle`` radians, (...) -> (..., 4)."""
    half = angle / 2
    zeros = torch.zeros_like(half)
    return torch.stack([torch.cos(half), zeros, zeros, torch.sin(half)], dim=-1)


def quaternion_geodesic_deg(a: Tensor, b: Tensor) -> Tensor:
    """Angle of the rotation taking a to b, in degrees, (...)."""
    a = a / a.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    b = b / b.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    dot = (a * b).sum(-1).abs().clamp(max=1.0)
    return torch.rad2deg(2 * torch.acos(dot))


def quaternion_to_euler_xyz(q: Tensor) -> Tensor:
    """wxyz -> extrinsic xyz Euler angles (alpha, beta, gamma) in radians.

    At gimbal lock (|beta| = 90 degrees) only alpha -/+ gamma is defined; alpha is
    then set to 0.
    """
    _check_quat(q)
    # float64: near gimbal lock the angles come from differences of products that
    # lose most of their float32 digits.
    r = quaternion_to_matrix(q.to(torch.float64))
    r00, r01, r10, r11 = r[..., 0, 0], r[..., 0, 1], r[..., 1, 0], r[..., 1, 1]
    r20, r21, r22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    cos_beta = torch.sqrt(r00 * r00 + r10 * r10)
    beta = torch.atan2(-r20, cos_beta)
    locked = cos_beta < 1e-7
    alpha = torch.where(locked, torch.zeros_like(beta), torch.atan2(r21, r22))
    gamma = torch.where(locked, torch.atan2(-r01, r11), torch.atan2(r10, r00))
    return torch.stack([alpha, beta, gamma], dim=-1).to(q.dtype if q.is_floating_point() else torch.float32)


def euler_xyz_to_quaternion(euler: Tensor) -> Tensor:
    """Extrinsic xyz Euler angles (..., 3) in radians -> sign-normalised wxyz."""
    if euler.shape[-1:] != (3,):
        raise ValueError(f"euler: expected (..., 3), got {tuple(euler.shape)}")
    e = euler.to(torch.float64)
    half = e / 2
    c, s = torch.cos(half), torch.sin(half)
    zero = torch.zeros_like(c[..., 0])
    qx = torch.stack([c[..., 0], s[..., 0], zero, zero], dim=-1)
    qy = torch.stack([c[..., 1], zero, s[..., 1], zero], dim=-1)
    qz = torch.stack([c[..., 2], zero, zero, s[..., 2]], dim=-1)
    # Extrinsic x, then y, then z: the later rotation multiplies from the left.
    q = quaternion_multiply(qz, quaternion_multiply(qy, qx))
    out_dtype = euler.dtype if euler.is_floating_point() else torch.float32
    return normalize_quaternion(q).to(out_dtype)


def num_rotation_bins(resolution: float = DEFAULT_RESOLUTION) -> int:
    bins = 360.0 / resolution
    if abs(bins - round(bins)) > 1e-9:
        raise ValueError(f"rotation resolution must divide 360, got {resolution}")
    return int(round(bins))


def quaternion_to_bins(q: Tensor, resolution: float = DEFAULT_RESOLUTION) -> Tensor:
    """wxyz (..., 4) -> int64 (..., 3) Euler bins in ``[0, 360 / resolution)``."""
    n = num_rotation_bins(resolution)
    deg = torch.rad2deg(quaternion_to_euler_xyz(normalize_quaternion(q.to(torch.float64))))
    bins = torch.round((deg + 180.0) / resolution).to(torch.int64)
    return torch.where(bins == n, torch.zeros_like(bins), bins)


def bins_to_quaternion(bins: Tensor, resolution: float = DEFAULT_RESOLUTION) -> Tensor:
    """int (..., 3) Euler bins -> float32 wxyz (..., 4), at the bin centres."""
    if bins.shape[-1:] != (3,):
        raise ValueError(f"rotation bins: expected (..., 3), got {tuple(bins.shape)}")
    deg = bins.to(torch.float64) * resolution - 180.0
    return euler_xyz_to_quaternion(torch.deg2rad(deg)).to(torch.float32)


def max_bin_roundtrip_error_deg(resolution: float = DEFAULT_RESOLUTION) -> float:
    """The worst geodesic error of quaternion -> bins -> quaternion (see module doc)."""
    return 0.5 * resolution * math.sqrt(5.0)

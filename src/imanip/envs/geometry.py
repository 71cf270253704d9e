"""Small pose helpers (quaternions are w, x, y, z, as in SAPIEN and ManiSkill)."""

from __future__ import annotations

import numpy as np


def normalize_quat(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-8):
        raise ValueError(f"quaternion has zero norm: {q.tolist()}")
    q = q / n
    # A quaternion and its negation are one rotation; fix the sign so w >= 0.
    return np.where(q[..., :1] < 0, -q, q)


def quat_angle_deg(q1, q2) -> float:
    """Geodesic angle between two rotations, in degrees."""
    q1, q2 = normalize_quat(q1), normalize_quat(q2)
    dot = float(np.clip(abs(np.sum(q1 * q2)), 0.0, 1.0))
    return float(np.degrees(2 * np.arccos(dot)))


def quat_multiply(a, b) -> np.ndarray:
    w1, x1, y1, z1 = np.asarray(a, dtype=np.float64)
    w2, x2, y2, z2 = np.asarray(b, dtype=np.float64)
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def axis_angle_quat(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def to_numpy(x) -> np.ndarray:
    """A torch tensor (on any device) or array-like as a numpy array."""
    if hasattr(x, "detach"):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def quat_yaw(q) -> float:
    """The heading (rotation about world z) of a wxyz quaternion that keeps z up."""
    w, x, y, z = np.asarray(q, dtype=np.float64)
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def quat_to_matrix(q) -> np.ndarray:
    """The 3x3 rotation matrix of a wxyz quaternion."""
    w, x, y, z = np.asarray(q, dtype=np.float64)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_rotate(q, v) -> np.ndarray:
    """Rotate the vector ``v`` by the wxyz quaternion ``q``."""
    return quat_to_matrix(q) @ np.asarray(v, dtype=np.float64)

"""Keyframe discovery on a dense demonstration (PerAct's heuristic).

A frame ``i > 0`` is a keyframe when the gripper's open/closed state changes there, when
it is the last frame, or when the arm stops: every joint velocity within ``delta`` of
zero, the gripper unchanged over frames ``i-2 .. i+1``, ``i`` not the penultimate frame,
and at least four frames since the previous stop. If the last two keyframes are
consecutive frames, the penultimate one is dropped.

Our motion executor slows to a crawl while it settles on a pose and holds still while the
gripper actuates, so the stop rule fires more than once per move.
:func:`merge_static_keyframes` folds such repeats into the last of them.
"""

from __future__ import annotations

import numpy as np


def discover_keyframes(gripper_open, joint_velocities, delta: float = 0.1, stop_gap: int = 4) -> list[int]:
    """Frame indices of the keyframes of one demonstration.

    Args:
        gripper_open: (T,) bool/0-1, the gripper state per frame.
        joint_velocities: (T, J) arm joint velocities per frame.
        delta: velocity tolerance for a stop (rad/s).
        stop_gap: frames that must pass after a stop before the next one counts.
    """
    g = np.asarray(gripper_open).astype(bool).reshape(-1)
    v = np.asarray(joint_velocities, dtype=np.float64)
    if v.ndim != 2 or v.shape[0] != g.shape[0]:
        raise ValueError(
            f"discover_keyframes: joint_velocities must be (T, J) with T={g.shape[0]} frames, got {v.shape}"
        )
    n = g.shape[0]
    keyframes: list[int] = []
    since_stop = 0  # counts down after a stop, as PerAct's stopped buffer
    for i in range(n):
        gripper_steady = (
            2 <= i < n - 2 and g[i] == g[i + 1] and g[i] == g[i - 1] and g[i - 2] == g[i - 1]
        )
        still = bool(np.all(np.abs(v[i]) <= delta))
        stopped = since_stop <= 0 and still and i != n - 2 and gripper_steady
        since_stop = stop_gap if stopped else since_stop - 1
        changed = i > 0 and g[i] != g[i - 1]
        if i > 0 and (changed or i == n - 1 or stopped):
            keyframes.append(i)
    if len(keyframes) > 1 and keyframes[-1] - 1 == keyframes[-2]:
        keyframes.pop(-2)
    return keyframes


def merge_static_keyframes(
    keyframes, positions, quaternions, gripper_open, position_tol: float = 0.01, rotation_tol_deg: float = 5.0
) -> list[int]:
    """Fold runs of keyframes at one tool pose with one gripper state into their last frame.

    "One pose" is within ``position_tol`` metres and ``rotation_tol_deg`` of the previous
    kept keyframe (by default under two 100^3 voxels and one rotation bin: closer keyframes
    are the settling of one move, not two moves). Keyframes still at the first frame's pose
    and gripper state are dropped: nothing has happened yet.
    """
    pos = np.asarray(positions, dtype=np.float64)
    quat = np.asarray(quaternions, dtype=np.float64)
    g = np.asarray(gripper_open).astype(bool).reshape(-1)

    def same(a: int, b: int) -> bool:
        dot = float(np.clip(abs(np.dot(quat[a], quat[b])), 0.0, 1.0))
        return (
            g[a] == g[b]
            and np.linalg.norm(pos[a] - pos[b]) < position_tol
            and np.degrees(2 * np.arccos(dot)) < rotation_tol_deg
        )

    out: list[int] = []
    for k in keyframes:
        anchor = out[-1] if out else 0
        if same(anchor, k):
            if out:
                out[-1] = k
            continue
        out.append(k)
    if keyframes and (not out or out[-1] != keyframes[-1]) and not same(0, keyframes[-1]):
        out.append(keyframes[-1])
    return out

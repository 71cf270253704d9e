"""The proprioception vector ``("obs", "low_dim")``: its layout, defined once.

The environment builds it at every step, the recorder for every stored frame, the policy
is sized by it and the SE(3) augmentation moves its tool position with the scene. PerAct's
layout, for a parallel gripper::

    [gripper open (0/1), finger 1, finger 2 (joint positions), tool x, y, z (world),
     timestep (1 at the start of an episode, -1 at its keyframe limit)]
"""

from __future__ import annotations

from typing import Sequence

import torch

LOW_DIM_FIELDS = ("gripper_open", "finger_1", "finger_2", "tcp_x", "tcp_y", "tcp_z", "timestep")
LOW_DIM = len(LOW_DIM_FIELDS)
#: ``(start, stop)`` of the world-frame tool position inside ``low_dim``
TCP_SLICE = (LOW_DIM_FIELDS.index("tcp_x"), LOW_DIM_FIELDS.index("tcp_z") + 1)


def timestep_feature(step: int, horizon: int) -> float:
    """1 at step 0, falling linearly to -1 at ``horizon`` (and held there)."""
    return 1.0 - 2.0 * min(int(step), horizon) / max(horizon, 1)


def low_dim_vector(gripper_open: bool, fingers: Sequence[float], tcp: Sequence[float], timestep: float) -> torch.Tensor:
    """The ``low_dim`` vector (float32) from its parts."""
    if len(fingers) != 2 or len(tcp) != 3:
        raise ValueError(f"low_dim_vector: needs 2 finger positions and a 3-d tool position, got "
                         f"{len(fingers)} and {len(tcp)}")
    values = [1.0 if gripper_open else 0.0, *(float(f) for f in fingers), *(float(x) for x in tcp), float(timestep)]
    return torch.tensor(values, dtype=torch.float32)

"""Workspace geometry shared by the camera, the voxelizer and the action space."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SceneBounds:
    """An axis-aligned box in the world frame (metres): what the policy can see and reach.

    The default box covers the ManiSkill table-top workspace in front of the Panda
    (table surface at z=0, robot base at x=-0.615): 0.64 m on each side, so a 32^3
    grid has 2 cm voxels and a 100^3 grid 6.4 mm voxels.
    """

    xmin: float = -0.32
    ymin: float = -0.32
    zmin: float = -0.01
    xmax: float = 0.32
    ymax: float = 0.32
    zmax: float = 0.63

    def __post_init__(self):
        for axis in "xyz":
            lo, hi = getattr(self, axis + "min"), getattr(self, axis + "max")
            if not hi > lo:
                raise ValueError(f"SceneBounds: {axis}max ({hi}) must be greater than {axis}min ({lo})")

    @classmethod
    def from_sequence(cls, values) -> "SceneBounds":
        values = [float(v) for v in values]
        if len(values) != 6:
            raise ValueError(
                f"SceneBounds needs 6 numbers (xmin, ymin, zmin, xmax, ymax, zmax), got {len(values)}"
            )
        return cls(*values)

    def as_tuple(self) -> tuple[float, float, float, float, float, float]:
        return (self.xmin, self.ymin, self.zmin, self.xmax, self.ymax, self.zmax)

    @property
    def low(self) -> np.ndarray:
        return np.array([self.xmin, self.ymin, self.zmin], dtype=np.float32)

    @property
    def high(self) -> np.ndarray:
        return np.array([self.xmax, self.ymax, self.zmax], dtype=np.float32)

    @property
    def center(self) -> np.ndarray:
        return (self.low + self.high) / 2

    def contains(self, xyz) -> np.ndarray:
        xyz = np.asarray(xyz)
        return np.all((xyz >= self.low) & (xyz <= self.high), axis=-1)

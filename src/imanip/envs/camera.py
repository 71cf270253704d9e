"""The front RGB-D camera: where it is, and how its depth becomes world-frame points."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera looking from ``eye`` at ``target`` (world frame, metres).

    The default is a front view from across the table, facing the robot, slightly
    from above, so the whole default :class:`~imanip.envs.scene.SceneBounds` box is
    in the image; ``fov`` is the vertical field of view in radians.
    """

    eye: tuple[float, float, float] = (0.62, 0.0, 0.52)
    target: tuple[float, float, float] = (-0.05, 0.0, 0.12)
    width: int = 128
    height: int = 128
    fov: float = 1.05
    near: float = 0.01
    far: float = 3.0
    name: str = "front"
    extra: dict = field(default_factory=dict, compare=False, hash=False)

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"CameraSpec: width/height must be positive, got {self.width}x{self.height}")
        if not 0 < self.fov < np.pi:
            raise ValueError(f"CameraSpec: fov must be in (0, pi) radians, got {self.fov}")
        if np.allclose(self.eye, self.target):
            raise ValueError("CameraSpec: eye and target must differ")

    def pose(self):
        """The camera pose as ManiSkill expects it (x forward, z up, SAPIEN convention)."""
        from mani_skill.utils import sapien_utils

        return sapien_utils.look_at(eye=list(self.eye), target=list(self.target))

    def maniskill_config(self) -> dict:
        """Overrides for one of ManiSkill's ``CameraConfig`` entries (``sensor_configs``)."""
        return dict(
            pose=self.pose(),
            width=int(self.width),
            height=int(self.height),
            fov=float(self.fov),
            near=float(self.near),
            far=float(self.far),
            **self.extra,
        )


def depth_to_points(depth: torch.Tensor, intrinsics: torch.Tensor, cam2world: torch.Tensor):
    """Back-project a depth image into world-frame points.

    Args:
        depth: (..., H, W) or (..., 1, H, W) depth in metres along the optical axis;
            zero or non-finite depth marks pixels with no surface.
        intrinsics: (..., 3, 3) OpenCV intrinsics.
        cam2world: (..., 4, 4) world-from-camera transform, OpenCV axes
            (x right, y down, z forward).

    Returns:
        points (..., H, W, 3) in the world frame and valid (..., H, W) bool.
    """
    if depth.dim() >= 3 and depth.shape[-3] == 1:
        depth = depth.squeeze(-3)
    if intrinsics.shape[-2:] != (3, 3):
        raise ValueError(f"depth_to_points: intrinsics must be (..., 3, 3), got {tuple(intrinsics.shape)}")
    if cam2world.shape[-2:] != (4, 4):
        raise ValueError(f"depth_to_points: cam2world must be (..., 4, 4), got {tuple(cam2world.shape)}")
    depth = depth.to(torch.float32)
    h, w = depth.shape[-2:]
    v, u = torch.meshgrid(
        torch.arange(h, dtype=torch.float32, device=depth.device) + 0.5,
        torch.arange(w, dtype=torch.float32, device=depth.device) + 0.5,
        indexing="ij",
    )
    k = intrinsics.to(torch.float32)
    fx = k[..., 0, 0, None, None]
    fy = k[..., 1, 1, None, None]
    cx = k[..., 0, 2, None, None]
    cy = k[..., 1, 2, None, None]
    x = (u - cx) / fx * depth
    y = (v - cy) / fy * depth
    cam = torch.stack([x, y, depth], dim=-1)
    rot = cam2world[..., :3, :3].to(torch.float32)
    trans = cam2world[..., :3, 3].to(torch.float32)
    world = torch.einsum("...ij,...hwj->...hwi", rot, cam) + trans[..., None, None, :]
    valid = torch.isfinite(depth) & (depth > 0)
    return world, valid

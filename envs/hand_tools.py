"""Objects and pose helpers shared by the tabletop tool skills (slide block, drag stick,
sweep to dustpan): flat coloured target squares, single rigid bodies made of boxes (a
block, a hooked stick, a broom, a dustpan) and the arithmetic that turns "put the held
tool here" into a tool-centre pose.

Every builder parks its actor off the table; the skill places it per episode.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import sapien
import torch

from mani_skill.utils.structs.pose import Pose

from imanip.envs.geometry import axis_angle_quat, quat_yaw

# Target squares are drawn a hair above the table so the table's own texture never
# z-fights with them in the front camera.
SQUARE_THICKNESS = 0.0005


def _material(rgba) -> sapien.render.RenderMaterial:
    return sapien.render.RenderMaterial(base_color=list(rgba))


def build_flat_square(scene, name: str, half: float, rgba, parked: Sequence[float] = (0.0, 0.6, 0.0)):
    """A flat, visual-only square lying on the table (nothing collides with it)."""
    if half <= 0:
        raise ValueError(f"build_flat_square: half must be positive, got {half}")
    builder = scene.create_actor_builder()
    builder.add_box_visual(
        pose=sapien.Pose(p=[0, 0, SQUARE_THICKNESS]),
        half_size=[half, half, SQUARE_THICKNESS],
        material=_material(rgba),
    )
    builder.initial_pose = sapien.Pose(p=list(parked))
    return builder.build_kinematic(name=name)


def build_boxes_actor(
    scene,
    name: str,
    boxes: Sequence[tuple[Sequence[float], Sequence[float], Sequence[float]]],
    kind: str = "dynamic",
    density: float = 500.0,
    parked: Sequence[float] = (0.0, 0.6, 0.05),
    visual_only: Sequence[int] = (),
):
    """One rigid actor from ``(centre, half_size, rgba)`` boxes in its own frame.

    ``visual_only`` lists boxes drawn without a collision shape (a dustpan's floor, which
    must not make a step that dirt catches on).
    """
    if kind not in ("dynamic", "kinematic"):
        raise ValueError(f"build_boxes_actor: kind must be 'dynamic' or 'kinematic', got {kind!r}")
    builder = scene.create_actor_builder()
    for i, (centre, half, rgba) in enumerate(boxes):
        pose = sapien.Pose(p=list(centre))
        if i not in visual_only:
            builder.add_box_collision(pose=pose, half_size=list(half), density=density)
        builder.add_box_visual(pose=pose, half_size=list(half), material=_material(rgba))
    builder.initial_pose = sapien.Pose(p=list(parked))
    return builder.build(name=name) if kind == "dynamic" else builder.build_kinematic(name=name)


def place(actor, xyz, yaw: float = 0.0) -> None:
    """Put an actor at ``xyz`` turned by ``yaw`` about the world z axis, at rest."""
    q = axis_angle_quat([0, 0, 1], yaw)
    actor.set_pose(
        Pose.create_from_pq(
            torch.from_numpy(np.asarray([xyz], dtype=np.float32)),
            torch.from_numpy(np.asarray([q], dtype=np.float32)),
        )
    )
    if actor.px_body_type == "dynamic":
        actor.set_linear_velocity(torch.zeros((1, 3)))
        actor.set_angular_velocity(torch.zeros((1, 3)))


def sapien_pose(entity) -> sapien.Pose:
    p = entity.pose.p[0].detach().cpu().numpy().astype(np.float64)
    q = entity.pose.q[0].detach().cpu().numpy().astype(np.float64)
    return sapien.Pose(p=p, q=q)


def yaw_of(entity) -> float:
    """The heading of an actor's local x axis in the table plane."""
    return quat_yaw(entity.pose.q[0].detach().cpu().numpy())


def to_local(entity, point) -> np.ndarray:
    """A world point in an actor's frame."""
    local = sapien_pose(entity).inv() * sapien.Pose(p=[float(c) for c in point])
    return np.asarray(local.p, dtype=np.float64)


def tcp_for_tool(tool_world: sapien.Pose, tool_in_tcp: sapien.Pose) -> tuple[np.ndarray, np.ndarray]:
    """The tool-centre pose that puts a held tool at ``tool_world`` (position, wxyz)."""
    tcp = tool_world * tool_in_tcp.inv()
    q = np.asarray(tcp.q, dtype=np.float64)
    return np.asarray(tcp.p, dtype=np.float64), (q if q[0] >= 0 else -q)


def flat_pose(xy, z: float, yaw: float) -> sapien.Pose:
    return sapien.Pose(p=[float(xy[0]), float(xy[1]), float(z)], q=list(axis_angle_quat([0, 0, 1], yaw)))


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    if n < 1e-9:
        raise ValueError("unit: zero-length direction")
    return v / n


def wrap_half_turn(angle: float) -> float:
    """An angle folded into (-pi/2, pi/2]: a parallel gripper is symmetric under a half turn."""
    a = (angle + np.pi / 2) % np.pi - np.pi / 2
    return float(a if a > -np.pi / 2 + 1e-9 else a + np.pi)

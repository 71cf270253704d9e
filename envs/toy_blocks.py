"""Cube blocks and the pose helpers the pick-and-place skills share (stack_blocks, put_in_drawer)."""

from __future__ import annotations

import numpy as np
import sapien
import torch

from mani_skill.utils.structs.pose import Pose

from imanip.envs.geometry import axis_angle_quat
from imanip.envs.geometry import quat_yaw as yaw_of  # noqa: F401 - the skills import it from here
from imanip.envs.skill import ROBOT_BASE

# Beyond this horizontal distance from the base the Panda's top-down grasps near the
# table run out of reach.
REACH = 0.76


def build_block(scene, name: str, half: float, rgba=(1.0, 1.0, 1.0, 1.0), density: float = 600.0):
    builder = scene.create_actor_builder()
    builder.add_box_collision(half_size=[half] * 3, density=density)
    builder.add_box_visual(half_size=[half] * 3, material=sapien.render.RenderMaterial(base_color=list(rgba)))
    # Parked below the table until an episode places it.
    builder.initial_pose = sapien.Pose(p=[0.0, 0.0, -1.0])
    return builder.build(name=name)


def place(actor, x: float, y: float, z: float, yaw: float = 0.0) -> None:
    """Put an actor at rest at a position with a yaw about the world z axis."""
    q = axis_angle_quat([0, 0, 1], yaw)
    actor.set_pose(
        Pose.create_from_pq(
            torch.from_numpy(np.asarray([[x, y, z]], dtype=np.float32)),
            torch.from_numpy(np.asarray([q], dtype=np.float32)),
        )
    )
    if hasattr(actor, "set_linear_velocity"):
        actor.set_linear_velocity(torch.zeros((1, 3)))
        actor.set_angular_velocity(torch.zeros((1, 3)))


def wrap_quarter(angle: float, prefer: float = 0.0) -> float:
    """The angle equal to ``angle`` modulo 90 degrees nearest to ``prefer`` (a cube's symmetry)."""
    return prefer + (angle - prefer + np.pi / 4) % (np.pi / 2) - np.pi / 4


def within_reach(p, reach: float = REACH) -> bool:
    """Whether a table-level point is near enough to the robot's base for a top-down grasp."""
    return float(np.hypot(p[0] - ROBOT_BASE[0], p[1] - ROBOT_BASE[1])) <= reach


def sample_apart(rng, n: int, x_range, y_range, min_dist: float, fixed=(), fixed_dist=(), reach: float = REACH, tries: int = 2000):
    """``n`` xy points in a box and within ``reach`` of the robot's base, pairwise
    ``min_dist`` apart and ``fixed_dist[i]`` from ``fixed[i]``.

    Points are drawn one at a time by rejection, with restarts, from ``rng`` only.
    """
    for _ in range(50):
        points: list[np.ndarray] = []
        for _ in range(tries):
            p = np.array([rng.uniform(*x_range), rng.uniform(*y_range)])
            if within_reach(p, reach) and all(np.linalg.norm(p - q) >= min_dist for q in points) and all(
                np.linalg.norm(p - np.asarray(f)) >= d for f, d in zip(fixed, fixed_dist)
            ):
                points.append(p)
                if len(points) == n:
                    return np.stack(points)
    raise RuntimeError(f"could not place {n} objects {min_dist} m apart in x {x_range}, y {y_range}")

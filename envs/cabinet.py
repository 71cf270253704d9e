"""A three-drawer cabinet made of boxes and prismatic joints (no downloaded assets).

Cabinet frame: origin on the floor at the cabinet's centre, drawers sliding out along
the local -y axis. Shared by the open-drawer and put-in-drawer skills.
"""

from __future__ import annotations

import numpy as np
import sapien

from imanip.envs.geometry import quat_rotate

PLACEMENTS = ("bottom", "middle", "top")
WIDTH, DEPTH = 0.26, 0.20  # along local x, y
DRAWER_H = 0.075
WALL = 0.01
PLINTH = 0.07  # raised so the hand, fingers vertical, clears the table at the bottom drawer
MAX_OPEN = 0.18
HANDLE_OUT = 0.035  # the handle bar's distance in front of the drawer face

# A drawer's box, in its link frame (centred on the drawer): inner half sizes of the
# sliding box, and the free space inside its walls, above its floor.
INNER_X = WIDTH / 2 - WALL - 0.004
INNER_Y = DEPTH / 2 - WALL / 2 - 0.004
INNER_HALF_H = DRAWER_H / 2 - 0.004
FLOOR_TOP = -INNER_HALF_H + 0.008
WALL_TOP = INNER_HALF_H * 0.8
CAVITY_X = INNER_X - WALL
CAVITY_Y = INNER_Y - WALL

BODY_RGBA = (0.55, 0.36, 0.22, 1.0)
DRAWER_RGBA = (0.70, 0.52, 0.33, 1.0)
HANDLE_RGBA = (0.15, 0.15, 0.15, 1.0)


def _box(link, center, half, rgba, collision=True):
    pose = sapien.Pose(p=list(center))
    if collision:
        link.add_box_collision(pose=pose, half_size=list(half))
    link.add_box_visual(pose=pose, half_size=list(half), material=sapien.render.RenderMaterial(base_color=list(rgba)))


def drawer_center_z(index: int) -> float:
    return PLINTH + WALL + DRAWER_H / 2 + index * (DRAWER_H + WALL)


def cabinet_height() -> float:
    return PLINTH + WALL + len(PLACEMENTS) * (DRAWER_H + WALL)


def build_cabinet(scene, name: str = "cabinet"):
    builder = scene.create_articulation_builder()
    root = builder.create_link_builder()
    root.set_name(f"{name}_body")
    h = cabinet_height()
    hx, hy = WIDTH / 2, DEPTH / 2
    _box(root, (0, 0, PLINTH / 2), (hx, hy, PLINTH / 2), BODY_RGBA)  # plinth
    _box(root, (0, hy - WALL / 2, h / 2), (hx, WALL / 2, h / 2), BODY_RGBA)  # back
    for side in (-1, 1):
        _box(root, (side * (hx - WALL / 2), 0, h / 2), (WALL / 2, hy, h / 2), BODY_RGBA)
    for i in range(len(PLACEMENTS) + 1):  # shelves, and the top
        z = PLINTH + WALL / 2 + i * (DRAWER_H + WALL)
        _box(root, (0, 0, z), (hx, hy, WALL / 2), BODY_RGBA)

    inner_x, inner_y, half_h = INNER_X, INNER_Y, INNER_HALF_H
    for i, placement in enumerate(PLACEMENTS):
        link = builder.create_link_builder(root)
        link.set_name(f"{name}_drawer_{placement}")
        link.set_joint_name(f"{name}_joint_{placement}")
        # The joint frame's x axis is the sliding direction: local -y of the cabinet.
        # The link frame sits at the drawer's centre with the cabinet's axes.
        turn = [np.cos(-np.pi / 4), 0, 0, np.sin(-np.pi / 4)]
        link.set_joint_properties(
            "prismatic",
            limits=[[0.0, MAX_OPEN]],
            pose_in_parent=sapien.Pose(p=[0, 0, drawer_center_z(i)], q=turn),
            pose_in_child=sapien.Pose(p=[0, 0, 0], q=turn),
            friction=0.0,
            damping=20.0,
        )
        front_y = -hy + WALL / 2
        _box(link, (0, front_y, 0), (inner_x, WALL / 2, half_h), DRAWER_RGBA)  # face
        _box(link, (0, 0, -half_h + 0.004), (inner_x - WALL, inner_y - WALL, 0.004), DRAWER_RGBA)  # floor
        _box(link, (0, inner_y - 0.004, 0), (inner_x - WALL, 0.004, half_h * 0.8), DRAWER_RGBA)  # back
        for side in (-1, 1):
            _box(link, (side * (inner_x - 0.004), 0, 0), (0.004, inner_y, half_h * 0.8), DRAWER_RGBA)
        # A vertical bar on two posts, sticking out of the face: the hand grasps it with its
        # fingers horizontal, so its wide side never sweeps the neighbouring drawers' handles.
        _box(link, (0, front_y - HANDLE_OUT, 0), (0.007, 0.007, 0.026), HANDLE_RGBA)
        for side in (-1, 1):
            _box(link, (0, front_y - HANDLE_OUT / 2, side * 0.02), (0.006, HANDLE_OUT / 2, 0.006), HANDLE_RGBA)
    builder.set_initial_pose(sapien.Pose(p=[0.0, 0.25, 0.0]))
    return builder.build(name=name, fix_root_link=True)


def pull_direction(cabinet) -> np.ndarray:
    q = cabinet.pose.q[0].cpu().numpy().astype(np.float64)
    return quat_rotate(q, [0.0, -1.0, 0.0])


def handle_world_pose(cabinet, index: int) -> tuple[np.ndarray, np.ndarray]:
    """The centre of drawer ``index``'s handle bar (world frame) and the pull direction."""
    link = cabinet.links_map[f"{cabinet.name}_drawer_{PLACEMENTS[index]}"]
    p = link.pose.p[0].cpu().numpy().astype(np.float64)
    front_y = -DEPTH / 2 + WALL / 2
    cab_q = cabinet.pose.q[0].cpu().numpy().astype(np.float64)
    return p + quat_rotate(cab_q, [0.0, front_y - HANDLE_OUT, 0.0]), pull_direction(cabinet)


def drawer_link(cabinet, index: int):
    return cabinet.links_map[f"{cabinet.name}_drawer_{PLACEMENTS[index]}"]


def to_drawer_frame(cabinet, index: int, point) -> np.ndarray:
    """A world point in drawer ``index``'s link frame (origin at the drawer's centre)."""
    link = drawer_link(cabinet, index)
    p = link.pose.p[0].cpu().numpy().astype(np.float64)
    w, x, y, z = link.pose.q[0].cpu().numpy().astype(np.float64)
    return quat_rotate((w, -x, -y, -z), np.asarray(point, dtype=np.float64) - p)


def drawer_to_world(cabinet, index: int, local) -> np.ndarray:
    link = drawer_link(cabinet, index)
    p = link.pose.p[0].cpu().numpy().astype(np.float64)
    q = link.pose.q[0].cpu().numpy().astype(np.float64)
    return p + quat_rotate(q, local)

"""Meat off grill: take the named piece of meat off the grill and put it on the table.

Scene: a grill (a dark firebox with a grate of bars on top, one kinematic body of boxes)
and two pieces of meat lying on the grate: "chicken", a golden capsule, and "steak", a
flat dark-red slab, both with their long side across the bars.

Variation (category, 2): which item the instruction names, chicken or steak.

Randomisation per episode: the grill's position (x in [0.03, 0.09], y in [-0.06, 0.06])
and yaw (+-15 degrees); which end of the grate holds which item; each item's position
(+-1 cm) and yaw (+-15 degrees) on its half of the grate.

Success (RLBench's meat_off_grill: the meat detected on the table beside the grill,
nothing grasped): the named item lies on the table outside the grill's footprint, below
the grate's height and not held by the gripper; the other item still lies on the grate.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch

from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.pose import Pose

from imanip.envs.geometry import quat_yaw

from imanip.envs.skill import SkillEnv, Waypoint, grasp_quat, yaw_quat

ITEMS = ("chicken", "steak")

GRILL_HALF = (0.09, 0.15)  # along the grill's local x, y
FIREBOX_H = 0.06
BAR_HALF_W = 0.004
BAR_HALF_H = 0.004
BAR_COUNT = 8
GRATE_TOP = FIREBOX_H + 2 * BAR_HALF_H

CHICKEN_RADIUS = 0.02
CHICKEN_HALF_LENGTH = 0.03  # the capsule's cylinder part, along the grill's y
STEAK_HALF = (0.03, 0.045, 0.0125)  # across the grasp, along the grill's y, thickness
ITEM_REST_Z = {"chicken": CHICKEN_RADIUS, "steak": STEAK_HALF[2]}  # centre height on a flat surface
ITEM_SLOT_Y = 0.075  # either side of the grill's centre

FIREBOX_RGBA = (0.12, 0.12, 0.13, 1.0)
BAR_RGBA = (0.62, 0.62, 0.64, 1.0)
ITEM_RGBA = {"chicken": (0.86, 0.62, 0.30, 1.0), "steak": (0.58, 0.13, 0.10, 1.0)}

# Where an item is put down: on the robot's side of the grill, on the table.
DROP_GAP = 0.08  # from the grill's edge to the item's centre
RELEASE_HEIGHT = 0.015  # the item is let go this far above the table
# Lower than this, some wrist yaws near the robot stop a few millimetres short of the pose.
MIN_RELEASE_TCP_Z = 0.035
LIFT_Z = 0.17
ON_TABLE_MAX_Z = 0.04


def _material(rgba):
    return sapien.render.RenderMaterial(base_color=list(rgba))


def build_grill(scene, name: str = "grill"):
    builder = scene.create_actor_builder()
    hx, hy = GRILL_HALF
    body = sapien.Pose(p=[0.0, 0.0, FIREBOX_H / 2])
    builder.add_box_collision(pose=body, half_size=[hx, hy, FIREBOX_H / 2])
    builder.add_box_visual(pose=body, half_size=[hx, hy, FIREBOX_H / 2], material=_material(FIREBOX_RGBA))
    # Bars run along x, so the items lying along y rest across several of them.
    for k in range(BAR_COUNT):
        y = -hy + 0.01 + k * (2 * hy - 0.02) / (BAR_COUNT - 1)
        pose = sapien.Pose(p=[0.0, y, FIREBOX_H + BAR_HALF_H])
        builder.add_box_collision(pose=pose, half_size=[hx, BAR_HALF_W, BAR_HALF_H])
        builder.add_box_visual(pose=pose, half_size=[hx, BAR_HALF_W, BAR_HALF_H], material=_material(BAR_RGBA))
    for x in (-hx, hx):  # the rails holding the bars
        pose = sapien.Pose(p=[x, 0.0, FIREBOX_H + BAR_HALF_H])
        builder.add_box_collision(pose=pose, half_size=[0.004, hy, BAR_HALF_H])
        builder.add_box_visual(pose=pose, half_size=[0.004, hy, BAR_HALF_H], material=_material(BAR_RGBA))
    builder.initial_pose = sapien.Pose(p=[0.06, 0.0, 0.0])
    # Kinematic rather than static: it is moved once per episode.
    return builder.build_kinematic(name=name)


def build_chicken(scene, name: str = "chicken"):
    builder = scene.create_actor_builder()
    axis_y = sapien.Pose(q=[np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])  # capsule x axis -> y
    builder.add_capsule_collision(pose=axis_y, radius=CHICKEN_RADIUS, half_length=CHICKEN_HALF_LENGTH, density=600)
    builder.add_capsule_visual(
        pose=axis_y, radius=CHICKEN_RADIUS, half_length=CHICKEN_HALF_LENGTH, material=_material(ITEM_RGBA["chicken"])
    )
    builder.initial_pose = sapien.Pose(p=[0.06, ITEM_SLOT_Y, GRATE_TOP + CHICKEN_RADIUS])
    return builder.build(name=name)


def build_steak(scene, name: str = "steak"):
    builder = scene.create_actor_builder()
    builder.add_box_collision(half_size=list(STEAK_HALF), density=600)
    builder.add_box_visual(half_size=list(STEAK_HALF), material=_material(ITEM_RGBA["steak"]))
    builder.initial_pose = sapien.Pose(p=[0.06, -ITEM_SLOT_Y, GRATE_TOP + STEAK_HALF[2]])
    return builder.build(name=name)


def _rotate_z(angle: float, v) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


@register_env("imanip/MeatOffGrill-v1", max_episode_steps=2000)
class MeatOffGrillEnv(SkillEnv):
    skill_name = "meat_off_grill"
    variation_type = "category"
    instruction_templates = ("take the {item} off the grill",)
    horizon = "medium"

    @classmethod
    def variations(cls):
        return [{"item": item} for item in ITEMS]

    def build_scene(self):
        self.grill = build_grill(self.scene)
        self.items = {"chicken": build_chicken(self.scene), "steak": build_steak(self.scene)}

    def initialize(self, params, rng):
        item = params["item"]
        if item not in ITEMS:
            raise ValueError(f"meat_off_grill: item must be one of {ITEMS}, got {item!r}")
        self.target = item
        gx, gy = rng.uniform(0.03, 0.09), rng.uniform(-0.06, 0.06)
        self.grill_yaw = rng.uniform(-np.radians(15), np.radians(15))
        self.grill.set_pose(
            Pose.create_from_pq(
                torch.from_numpy(np.asarray([[gx, gy, 0.0]], dtype=np.float32)),
                torch.from_numpy(np.asarray([yaw_quat(self.grill_yaw)], dtype=np.float32)),
            )
        )
        chicken_side = 1.0 if rng.rand() < 0.5 else -1.0
        for name, side in (("chicken", chicken_side), ("steak", -chicken_side)):
            local = np.array([rng.uniform(-0.01, 0.01), side * ITEM_SLOT_Y + rng.uniform(-0.01, 0.01), 0.0])
            p = np.array([gx, gy, 0.0]) + _rotate_z(self.grill_yaw, local)
            p[2] = GRATE_TOP + ITEM_REST_Z[name] + 0.001
            yaw = self.grill_yaw + rng.uniform(-np.radians(15), np.radians(15))
            actor = self.items[name]
            actor.set_pose(
                Pose.create_from_pq(
                    torch.from_numpy(np.asarray([p], dtype=np.float32)),
                    torch.from_numpy(np.asarray([yaw_quat(yaw)], dtype=np.float32)),
                )
            )
            actor.set_linear_velocity(torch.zeros((1, 3)))
            actor.set_angular_velocity(torch.zeros((1, 3)))

    @property
    def other(self) -> str:
        return ITEMS[1 - ITEMS.index(self.target)]

    def grill_local(self, p: torch.Tensor) -> torch.Tensor:
        """A world point in the grill's frame (x, y only)."""
        g = self.grill.pose.p[0]
        d = p[:2] - g[:2]
        c, s = float(np.cos(self.grill_yaw)), float(np.sin(self.grill_yaw))
        return torch.stack([c * d[0] + s * d[1], -s * d[0] + c * d[1]])

    def on_grill(self, name: str) -> torch.Tensor:
        p = self.items[name].pose.p[0]
        local = self.grill_local(p)
        inside = (local[0].abs() <= GRILL_HALF[0]) & (local[1].abs() <= GRILL_HALF[1])
        return inside & (p[2] >= GRATE_TOP)

    def on_table_beside(self, name: str) -> torch.Tensor:
        p = self.items[name].pose.p[0]
        local = self.grill_local(p)
        outside = (local[0].abs() > GRILL_HALF[0]) | (local[1].abs() > GRILL_HALF[1])
        return outside & (p[2] <= ON_TABLE_MAX_Z)

    def evaluate(self):
        taken = self.on_table_beside(self.target) & ~self.agent.is_grasping(self.items[self.target])[0]
        kept = self.on_grill(self.other)
        return dict(success=self.success_tensor(taken & kept), target_taken=taken.reshape(1), other_kept=kept.reshape(1))

    def expert(self):
        item_p, item_q = self.pose_of(self.items[self.target])
        # The fingers close across the item's short side: along its local x, which is the
        # grasp_quat's finger axis (-y) turned by the item's yaw plus a quarter turn.
        yaw = quat_yaw(item_q) + np.pi / 2
        q = grasp_quat(yaw)
        grasp = item_p.copy()
        above = np.array([grasp[0], grasp[1], LIFT_Z])
        yield Waypoint(above, q, True)
        yield Waypoint(grasp, q, False)
        yield Waypoint(above, q, False)
        # Straight towards the robot, out past the grill's near edge.
        g, _ = self.pose_of(self.grill)
        local = _rotate_z(-self.grill_yaw, item_p - g)
        local[0] = -GRILL_HALF[0] - DROP_GAP
        drop = g + _rotate_z(self.grill_yaw, local)
        tcp_p, _ = self.tcp_pose()
        hang = self.pose_of(self.items[self.target])[0] - tcp_p
        release = np.array([drop[0], drop[1], ITEM_REST_Z[self.target] + RELEASE_HEIGHT]) - hang
        release[2] = max(release[2], MIN_RELEASE_TCP_Z)
        yield Waypoint(np.array([release[0], release[1], LIFT_Z]), q, False)
        yield Waypoint(release, q, True)
        yield Waypoint(np.array([release[0], release[1], LIFT_Z]), q, True)

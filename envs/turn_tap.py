"""Turn tap: turn the named handle of a two-handled tap.

Scene: a tap articulation built from primitives: a fixed body (a long base, a column
with a spout) and two lever handles on posts, each on a revolute joint about its
vertical axis, with joint friction so that a handle stays where it is left.

Variation (placement, 2): "left" or "right", seen from the robot (the robot looks along
world +x, so its left is +y). The front camera faces the robot: the left tap appears on
the image's right.

Randomisation per episode: the tap's position (x in [0.02, 0.10], y in [-0.05, 0.05])
and yaw (+-20 degrees); both handles start closed (angle 0).

Success (RLBench's turn_tap: the named handle's joint turned by about 90 degrees): the
named handle is turned by at least 60 degrees either way, the other by less than 20.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch

from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.pose import Pose

from imanip.envs.skill import SkillEnv, Waypoint, grasp_quat

SIDES = ("left", "right")
SIDE_SIGN = {"left": 1.0, "right": -1.0}  # along the tap's local y

BASE_HALF = (0.035, 0.15, 0.02)
COLUMN_RADIUS = 0.018
COLUMN_TOP = 0.115
SPOUT_LENGTH = 0.07
HANDLE_OFFSET = 0.11  # the handles' axes, either side of the column along local y
POST_RADIUS = 0.009
POST_TOP = 0.085
LEVER_HALF = (0.04, 0.009, 0.008)  # a bar along local x, centred on the axis
END_RADIUS = 0.012

TURN_ANGLE = np.radians(90)
GRASP_BELOW_CENTRE = 0.002  # the fingertips (tcp) just below the lever's mid-height
SUCCESS_ANGLE = np.radians(60)
OTHER_MAX_ANGLE = np.radians(20)

BODY_RGBA = (0.72, 0.74, 0.78, 1.0)
HANDLE_RGBA = (0.10, 0.10, 0.12, 1.0)

_UPRIGHT = [np.cos(-np.pi / 4), 0.0, np.sin(-np.pi / 4), 0.0]  # cylinder x axis -> z


def _material(rgba):
    return sapien.render.RenderMaterial(base_color=list(rgba))


def _box(link, center, half, rgba):
    pose = sapien.Pose(p=list(center))
    link.add_box_collision(pose=pose, half_size=list(half))
    link.add_box_visual(pose=pose, half_size=list(half), material=_material(rgba))


def _vertical_cylinder(link, center, radius, height, rgba):
    pose = sapien.Pose(p=list(center), q=_UPRIGHT)
    link.add_cylinder_collision(pose=pose, radius=radius, half_length=height / 2)
    link.add_cylinder_visual(pose=pose, radius=radius, half_length=height / 2, material=_material(rgba))


def build_tap(scene, name: str = "tap"):
    builder = scene.create_articulation_builder()
    body = builder.create_link_builder()
    body.set_name(f"{name}_body")
    base_top = 2 * BASE_HALF[2]
    _box(body, (0.0, 0.0, BASE_HALF[2]), BASE_HALF, BODY_RGBA)
    _vertical_cylinder(body, (0.0, 0.0, (base_top + COLUMN_TOP) / 2), COLUMN_RADIUS, COLUMN_TOP - base_top, BODY_RGBA)
    # The spout points away from the robot, so the hand never meets it.
    _box(body, (SPOUT_LENGTH / 2, 0.0, COLUMN_TOP - 0.01), (SPOUT_LENGTH / 2, 0.012, 0.01), BODY_RGBA)
    _box(body, (SPOUT_LENGTH - 0.008, 0.0, COLUMN_TOP - 0.03), (0.008, 0.01, 0.012), BODY_RGBA)
    for side in SIDES:
        y = SIDE_SIGN[side] * HANDLE_OFFSET
        _vertical_cylinder(body, (0.0, y, (base_top + POST_TOP) / 2), POST_RADIUS, POST_TOP - base_top, BODY_RGBA)
        link = builder.create_link_builder(body)
        link.set_name(f"{name}_handle_{side}")
        link.set_joint_name(f"{name}_joint_{side}")
        # The joint frame's x axis is the rotation axis: turned onto the vertical.
        link.set_joint_properties(
            "revolute",
            limits=[[-np.pi, np.pi]],
            pose_in_parent=sapien.Pose(p=[0.0, y, POST_TOP], q=_UPRIGHT),
            pose_in_child=sapien.Pose(q=_UPRIGHT),
            friction=0.3,
            damping=0.5,
        )
        # The link frame sits on the axis at the post's top, with the tap's axes.
        _box(link, (0.0, 0.0, LEVER_HALF[2]), LEVER_HALF, HANDLE_RGBA)
        for end in (-1, 1):
            _vertical_cylinder(link, (end * LEVER_HALF[0], 0.0, LEVER_HALF[2]), END_RADIUS, 2 * LEVER_HALF[2], HANDLE_RGBA)
    builder.set_initial_pose(sapien.Pose(p=[0.06, 0.0, 0.0]))
    return builder.build(name=name, fix_root_link=True)


@register_env("imanip/TurnTap-v1", max_episode_steps=2000)
class TurnTapEnv(SkillEnv):
    skill_name = "turn_tap"
    variation_type = "placement"
    instruction_templates = ("turn {side} tap",)
    horizon = "short"

    @classmethod
    def variations(cls):
        return [{"side": s} for s in SIDES]

    def build_scene(self):
        self.tap = build_tap(self.scene, name="tap")
        self.joint_index = {
            side: [j.name for j in self.tap.active_joints].index(f"tap_joint_{side}") for side in SIDES
        }

    def initialize(self, params, rng):
        side = params["side"]
        if side not in SIDES:
            raise ValueError(f"turn_tap: side must be one of {SIDES}, got {side!r}")
        self.side = side
        x = rng.uniform(0.02, 0.10)
        y = rng.uniform(-0.05, 0.05)
        self.tap_yaw = rng.uniform(-np.radians(20), np.radians(20))
        q = [np.cos(self.tap_yaw / 2), 0.0, 0.0, np.sin(self.tap_yaw / 2)]
        self.tap.set_pose(
            Pose.create_from_pq(
                torch.from_numpy(np.asarray([[x, y, 0.0]], dtype=np.float32)),
                torch.from_numpy(np.asarray([q], dtype=np.float32)),
            )
        )
        n = len(self.tap.active_joints)
        self.tap.set_qpos(torch.zeros((1, n)))
        self.tap.set_qvel(torch.zeros((1, n)))

    def handle_angles(self) -> dict[str, torch.Tensor]:
        qpos = self.tap.get_qpos()[0]
        return {side: qpos[self.joint_index[side]] for side in SIDES}

    def handle_position(self, side: str) -> np.ndarray:
        """World position of the handle's axis at the lever's mid-height."""
        link = self.tap.links_map[f"tap_handle_{side}"]
        p, _ = self.pose_of(link)
        return p + np.array([0.0, 0.0, LEVER_HALF[2]])

    def evaluate(self):
        angles = self.handle_angles()
        other = SIDES[1 - SIDES.index(self.side)]
        turned = angles[self.side].abs() >= SUCCESS_ANGLE
        still = angles[other].abs() < OTHER_MAX_ANGLE
        return dict(
            success=self.success_tensor(turned & still),
            target_angle=angles[self.side].reshape(1),
            other_angle=angles[other].reshape(1),
        )

    def expert(self):
        p = self.handle_position(self.side)
        # Fingers close across the lever (along the tap's y axis) at its axis; turning the
        # wrist about that vertical axis turns the handle. Counter-clockwise seen from above,
        # as a tap opens; from the start yaw this keeps the Panda's last joint well inside its range.
        start = grasp_quat(self.tap_yaw)
        turned = grasp_quat(self.tap_yaw + TURN_ANGLE)
        grasp = p - np.array([0.0, 0.0, GRASP_BELOW_CENTRE])
        above = grasp + np.array([0.0, 0.0, 0.08])
        yield Waypoint(above, start, True)
        yield Waypoint(grasp, start, False)
        yield Waypoint(grasp, turned, False)
        yield Waypoint(grasp, turned, True)
        yield Waypoint(above, turned, True)

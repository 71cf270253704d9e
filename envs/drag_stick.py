"""Drag stick: fetch a cube from beyond the arm's reach with a hooked stick.

Scene: a cube far out on the table (x in [0.23, 0.27], past where the gripper reaches
pointing down, about x = 0.19), two flat 7 cm squares nearer the robot, side by side
(one of the variation's colour, one of a random other colour), and an L-shaped stick
(a 32 cm shaft with a 10 cm hook at its far end, pointing +y) lying along x on the
robot's right (-y).

Variation (colour, 20): the target square's colour, one of the paper's twenty.

Randomisation per episode: the squares' row (x in [0.0, 0.05], centre |y| <= 0.02,
spacing 12 to 16 cm) and which of the two is the target, the distractor's colour, the
cube's position (beside the row's centre, |dy| <= 0.02) and yaw (+-30 deg), the stick's
position and yaw (+-5 deg).

Success (RLBench's drag_stick): the cube's centre lies inside the target square (in the
square's frame) with the cube resting on the table.

Expert: grasp the shaft from above, lift the stick, turn it so the shaft points along
the cube-to-target line, lower the hook just beyond the cube and drag straight back until
the cube sits on the target. The held stick's pose in the hand is measured after the lift,
so a grasp that lands off-centre is accounted for.
"""

from __future__ import annotations

import numpy as np
import sapien

from mani_skill.utils.registration import register_env

from imanip.envs.skill import SkillEnv, Waypoint, grasp_quat, set_color

from .colors import COLOR_NAMES, COLORS, other_colors
from .hand_tools import (
    build_boxes_actor,
    build_flat_square,
    flat_pose,
    place,
    sapien_pose,
    tcp_for_tool,
    to_local,
    unit,
    yaw_of,
)

CUBE_HALF = 0.02
SQUARE_HALF = 0.035
CUBE_RGBA = (0.30, 0.30, 0.36, 1.0)
STICK_RGBA = (0.30, 0.20, 0.12, 1.0)
# The stick's frame: origin at the shaft's centre, shaft along x, hook at +x bending to +y.
SHAFT_HALF = (0.16, 0.01, 0.015)
HOOK_CENTRE = (0.15, 0.055, 0.0)
HOOK_HALF = (0.01, 0.055, 0.015)
HOOK_INNER_X = HOOK_CENTRE[0] - HOOK_HALF[0]
GRASP_X = -0.06  # where the fingers close on the shaft
CUBE_LANE_Y = 0.06  # the cube travels between the shaft and the hook's tip
HOOK_CLEARANCE = 0.03  # how far past the cube the hook comes down
GRASP_Z = 0.018
CARRY_Z = 0.10
DRAG_LIFT = 0.004  # the stick's bottom above the table while dragging


def build_stick(scene, name: str = "stick"):
    return build_boxes_actor(
        scene,
        name,
        [((0, 0, 0), SHAFT_HALF, STICK_RGBA), (HOOK_CENTRE, HOOK_HALF, STICK_RGBA)],
        density=500.0,
    )


@register_env("imanip/DragStick-v1", max_episode_steps=2000)
class DragStickEnv(SkillEnv):
    skill_name = "drag_stick"
    variation_type = "colour"
    instruction_templates = ("use the stick to drag the cube onto the {color} target",)
    horizon = "medium"

    @classmethod
    def variations(cls):
        return [{"color": c} for c in COLOR_NAMES]

    def build_scene(self):
        self.cube = build_boxes_actor(self.scene, "cube", [((0, 0, 0), (CUBE_HALF,) * 3, CUBE_RGBA)], density=1000.0)
        self.stick = build_stick(self.scene)
        self.target = build_flat_square(self.scene, "target", SQUARE_HALF, COLORS["red"], parked=(0.0, 0.6, 0.0))
        self.distractor = build_flat_square(self.scene, "distractor", SQUARE_HALF, COLORS["blue"], parked=(0.0, 0.7, 0.0))

    def initialize(self, params, rng):
        color = params["color"]
        self.distractor_color = other_colors(color, rng, 1)[0]
        set_color(self.target, COLORS[color])
        set_color(self.distractor, COLORS[self.distractor_color])
        row_x = rng.uniform(0.0, 0.05)
        row_y = rng.uniform(-0.02, 0.02)
        half_gap = rng.uniform(0.06, 0.08)
        side = 1 if rng.rand() < 0.5 else -1
        place(self.target, [row_x, row_y + side * half_gap, 0.0])
        place(self.distractor, [row_x, row_y - side * half_gap, 0.0])
        place(
            self.cube,
            [rng.uniform(0.23, 0.27), row_y + rng.uniform(-0.02, 0.02), CUBE_HALF],
            rng.uniform(-np.radians(30), np.radians(30)),
        )
        place(
            self.stick,
            [rng.uniform(0.08, 0.12), rng.uniform(-0.25, -0.22), SHAFT_HALF[2]],
            rng.uniform(-np.radians(5), np.radians(5)),
        )

    def evaluate(self):
        local = to_local(self.target, self.cube.pose.p[0].cpu().numpy())
        inside = bool(np.all(np.abs(local[:2]) <= SQUARE_HALF))
        resting = bool(self.cube.pose.p[0, 2].item() < CUBE_HALF + 0.01)
        return dict(success=self.success_tensor(inside and resting))

    def expert(self):
        yaw = yaw_of(self.stick)
        grasp = (sapien_pose(self.stick) * sapien.Pose(p=[GRASP_X, 0.0, 0.0])).p
        q = grasp_quat(yaw)
        yield Waypoint(np.array([grasp[0], grasp[1], CARRY_Z]), q, True)
        yield Waypoint(np.array([grasp[0], grasp[1], GRASP_Z]), q, False)
        yield Waypoint(np.array([grasp[0], grasp[1], CARRY_Z]), q, False)

        tcp_p, tcp_q = self.tcp_pose()
        tcp = sapien.Pose(p=list(tcp_p), q=list(tcp_q))
        stick_in_tcp = tcp.inv() * sapien_pose(self.stick)
        cube = self.cube.pose.p[0, :2].cpu().numpy().astype(np.float64)
        goal = self.target.pose.p[0, :2].cpu().numpy().astype(np.float64)
        out = unit(cube - goal)  # the shaft points from the hand out towards the cube
        heading = float(np.arctan2(out[1], out[0]))
        rot = np.array([[np.cos(heading), -np.sin(heading)], [np.sin(heading), np.cos(heading)]])
        low_z = SHAFT_HALF[2] + DRAG_LIFT

        def origin_for(cube_xy, local_x):
            return cube_xy - rot @ np.array([local_x, CUBE_LANE_Y])

        start = origin_for(cube, HOOK_INNER_X - CUBE_HALF - HOOK_CLEARANCE)
        end = origin_for(goal, HOOK_INNER_X - CUBE_HALF)
        for xy, z in ((start, CARRY_Z), (start, low_z), (end, low_z)):
            p, q = tcp_for_tool(flat_pose(xy, z, heading), stick_in_tcp)
            yield Waypoint(p, q, False)

"""Slide block: push a block across the table onto the target square of the named colour.

Scene: a grey block on the table and four flat target squares around it, one per fixed
colour (red, green, blue, yellow), each 8 cm wide, at the four points of a cross centred
on the block.

Variation (colour, 4): which target square the block must reach.

Randomisation per episode: the block's position (x in [0, 0.04], |y| <= 0.05) and yaw
(the cross's heading +-10 deg), the cross's heading (+-20 deg), its arm length (13 to
15 cm) and which colour sits at which arm (a random permutation).

Success (RLBench's slide_block_to_color_target): the block's centre lies inside the named
square (in the square's frame) with the block resting on the table, not lifted.

Expert: the gripper closes in the air behind the block, drops to the table and pushes
the block along the straight line to the square's centre, with the closed fingers side by
side across the push for a wide contact; if the block ends off the centre, it pushes once
more from where the block now lies.
"""

from __future__ import annotations

import numpy as np

from mani_skill.utils.registration import register_env

from imanip.envs.skill import SkillEnv, Waypoint, grasp_quat

from .colors import COLORS
from .hand_tools import build_boxes_actor, build_flat_square, place, to_local, unit, wrap_half_turn

TARGET_COLORS = ("red", "green", "blue", "yellow")
BLOCK_HALF = 0.02
TARGET_HALF = 0.04
BLOCK_RGBA = (0.35, 0.35, 0.38, 1.0)
PUSH_Z = 0.018  # tool centre height while pushing: the fingertips low on the block's face
HOVER_Z = 0.08
FINGER_HALF = 0.011  # closed fingertips' half extent along the push
START_GAP = 0.03  # room between fingertips and block before the push begins
CORRECT_TOLERANCE = 0.012


@register_env("imanip/SlideBlock-v1", max_episode_steps=2000)
class SlideBlockEnv(SkillEnv):
    skill_name = "slide_block"
    variation_type = "colour"
    instruction_templates = ("slide the block to {color} target",)
    horizon = "short"

    @classmethod
    def variations(cls):
        return [{"color": c} for c in TARGET_COLORS]

    def build_scene(self):
        self.block = build_boxes_actor(
            self.scene, "block", [((0, 0, 0), (BLOCK_HALF,) * 3, BLOCK_RGBA)], density=1000.0
        )
        self.targets = [
            build_flat_square(self.scene, f"target_{c}", TARGET_HALF, COLORS[c], parked=(0.0, 0.6 + 0.1 * i, 0.0))
            for i, c in enumerate(TARGET_COLORS)
        ]

    def initialize(self, params, rng):
        centre = np.array([rng.uniform(0.0, 0.04), rng.uniform(-0.05, 0.05)])
        heading = rng.uniform(-np.radians(20), np.radians(20))
        arm = rng.uniform(0.13, 0.15)
        slots = rng.permutation(4)
        for square, slot in zip(self.targets, slots):
            a = heading + slot * np.pi / 2
            place(square, [centre[0] + arm * np.cos(a), centre[1] + arm * np.sin(a), 0.0], heading)
        place(self.block, [centre[0], centre[1], BLOCK_HALF], heading + rng.uniform(-np.radians(10), np.radians(10)))
        self.target = self.targets[TARGET_COLORS.index(params["color"])]

    def block_in_target(self) -> np.ndarray:
        """The block's centre in the named square's frame."""
        return to_local(self.target, self.block.pose.p[0].cpu().numpy())

    def evaluate(self):
        local = self.block_in_target()
        inside = bool(np.all(np.abs(local[:2]) <= TARGET_HALF))
        resting = bool(self.block.pose.p[0, 2].item() < BLOCK_HALF + 0.01)
        return dict(success=self.success_tensor(inside and resting), over_target=self.success_tensor(inside))

    def _push(self, block_xy, goal_xy):
        u = unit(goal_xy - block_xy)
        q = grasp_quat(wrap_half_turn(np.arctan2(u[1], u[0])))
        start = block_xy - u * (BLOCK_HALF + FINGER_HALF + START_GAP)
        end = goal_xy - u * (BLOCK_HALF + FINGER_HALF)
        yield Waypoint(np.array([*start, HOVER_Z]), q, False)
        yield Waypoint(np.array([*start, PUSH_Z]), q, False)
        yield Waypoint(np.array([*end, PUSH_Z]), q, False)

    def expert(self):
        goal = self.target.pose.p[0, :2].cpu().numpy().astype(np.float64)
        for _ in range(3):
            block = self.block.pose.p[0, :2].cpu().numpy().astype(np.float64)
            if np.linalg.norm(goal - block) < CORRECT_TOLERANCE:
                return
            yield from self._push(block, goal)

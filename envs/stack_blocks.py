"""Stack blocks: stack a number of blocks of one colour on a marked stacking area.

Scene: eight 4 cm cubes on the table, four of the target colour and four of one
distractor colour, and a flat square stacking area (a visual mark on the table).

Variations (colour and count, 60): the 20 colours times a count of 2, 3 or 4 blocks,
as in RLBench's stack_blocks (the paper's appendix gives 1-3 as its general count set,
but stacking one block is only placing it). Variation ``i`` has colour
``COLOR_NAMES[i // 3]`` and count ``2 + i % 3``.

Randomisation per episode: the distractor colour (any other colour), the stacking
area's position and yaw, and every block's position (at least 9.5 cm apart, and
clear of the area) and yaw.

Success (RLBench's: ``count`` target blocks detected on the stacking area, and nothing
grasped): at least ``count`` target-colour blocks form a column standing on the area:
one resting on the table with its centre inside the area, each next one resting on
the one below (height one block higher, within 1 cm; centre within half a block of
the lower one's), and the gripper holds no target block.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch

from mani_skill.utils.registration import register_env

from imanip.envs.skill import SkillEnv, Waypoint, grasp_quat, set_color

from .colors import COLOR_NAMES, COLORS, other_colors
from .toy_blocks import build_block, place, sample_apart, wrap_quarter, yaw_of

COUNTS = (2, 3, 4)
NUM_TARGET = 4
NUM_DISTRACTOR = 4
HALF = 0.02
SIZE = 2 * HALF
AREA_HALF = 0.05
AREA_RGBA = (0.93, 0.85, 0.55, 1.0)

X_RANGE = (-0.13, 0.16)
Y_RANGE = (-0.26, 0.26)
BLOCK_SPACING = 0.095
AREA_CLEARANCE = 0.13  # area centre to any block's centre
LEVEL_TOLERANCE = 0.01

# The carried block's bottom passes this far above the top of the stack it goes on
# (so also at least 5 cm above the blocks on the table).
CARRY_CLEARANCE = 0.09
RELEASE_GAP = 0.006


@register_env("imanip/StackBlocks-v1", max_episode_steps=2000)
class StackBlocksEnv(SkillEnv):
    skill_name = "stack_blocks"
    variation_type = "colour, count"
    instruction_templates = ("stack {count} {color} blocks",)
    horizon = "long"

    @classmethod
    def variations(cls):
        return [dict(color=c, count=n) for c in COLOR_NAMES for n in COUNTS]

    def build_scene(self):
        self.targets = [build_block(self.scene, f"target_block_{k}", HALF) for k in range(NUM_TARGET)]
        self.distractors = [build_block(self.scene, f"distractor_block_{k}", HALF) for k in range(NUM_DISTRACTOR)]
        builder = self.scene.create_actor_builder()
        # A thin mark with no collision: blocks on the area rest on the table itself.
        builder.add_box_visual(
            half_size=[AREA_HALF, AREA_HALF, 0.0005],
            material=sapien.render.RenderMaterial(base_color=list(AREA_RGBA)),
        )
        builder.initial_pose = sapien.Pose(p=[0.0, 0.0, 0.0005])
        self.area = builder.build_kinematic(name="stacking_area")

    def initialize(self, params, rng):
        self.count = int(params["count"])
        self.distractor_color = other_colors(params["color"], rng, 1)[0]
        area_xy = sample_apart(rng, 1, X_RANGE, Y_RANGE, 0.0, reach=0.72)[0]
        self.area_yaw = rng.uniform(0, np.pi / 2)
        place(self.area, area_xy[0], area_xy[1], 0.0005, self.area_yaw)
        xy = sample_apart(
            rng, NUM_TARGET + NUM_DISTRACTOR, X_RANGE, Y_RANGE, BLOCK_SPACING, fixed=[area_xy], fixed_dist=[AREA_CLEARANCE]
        )
        for k, block in enumerate(self.targets + self.distractors):
            place(block, xy[k, 0], xy[k, 1], HALF, rng.uniform(0, np.pi / 2))
        for block in self.targets:
            set_color(block, COLORS[params["color"]])
        for block in self.distractors:
            set_color(block, COLORS[self.distractor_color])

    # -- success ---------------------------------------------------------------------
    def _in_area(self, xy: np.ndarray) -> bool:
        c, s = np.cos(self.area_yaw), np.sin(self.area_yaw)
        a, _ = self.pose_of(self.area)
        d = xy - a[:2]
        local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
        return bool(np.all(np.abs(local) <= AREA_HALF))

    def stack_height(self) -> int:
        """How many target blocks stand in one column on the area."""
        pos = [self.pose_of(b)[0] for b in self.targets]
        column = [p for p in pos if abs(p[2] - HALF) <= LEVEL_TOLERANCE and self._in_area(p[:2])]
        best = 0
        for base in column:
            height, below = 1, base
            while True:
                above = [
                    p
                    for p in pos
                    if abs(p[2] - below[2] - SIZE) <= LEVEL_TOLERANCE and np.linalg.norm(p[:2] - below[:2]) <= HALF
                ]
                if not above:
                    break
                height, below = height + 1, above[0]
            best = max(best, height)
        return best

    def evaluate(self):
        height = self.stack_height()
        grasped = any(bool(self.agent.is_grasping(b)[0]) for b in self.targets)
        return dict(
            success=self.success_tensor(height >= self.count and not grasped),
            stack_height=torch.tensor([height]),
        )

    # -- expert ----------------------------------------------------------------------
    def _grasp_yaw(self, block) -> float:
        """Of the block's two face-to-face grasps, the one whose fingers land farther from other blocks."""
        p, q = self.pose_of(block)
        base = wrap_quarter(yaw_of(q))
        others = np.array([self.pose_of(b)[0][:2] for b in self.targets + self.distractors if b is not block])
        best, best_clear = base, -1.0
        # The gripper is symmetric under a half turn, so +-90 degrees are one grasp.
        for yaw in (base, base + np.pi / 2 if base < 0 else base - np.pi / 2):
            # The fingers close along the tool y axis: world direction (-sin, cos) for this yaw.
            axis = np.array([-np.sin(yaw), np.cos(yaw)])
            fingers = p[:2] + np.outer([-1, 1], axis) * (HALF + 0.025)
            clear = np.linalg.norm(others[:, None] - fingers[None], axis=-1).min()
            if clear > best_clear:
                best, best_clear = yaw, clear
        return best

    def expert(self):
        area_p, _ = self.pose_of(self.area)
        chosen = sorted(self.targets, key=lambda b: np.linalg.norm(self.pose_of(b)[0][:2] - area_p[:2]))[: self.count]
        below_xy, below_yaw = area_p[:2], self.area_yaw
        for level, block in enumerate(chosen):
            p, _ = self.pose_of(block)
            yaw = self._grasp_yaw(block)
            q = grasp_quat(yaw)
            carry_z = level * SIZE + CARRY_CLEARANCE + HALF
            yield Waypoint(np.array([p[0], p[1], HALF + 0.08]), q, True)
            yield Waypoint(np.array([p[0], p[1], HALF]), q, False)
            yield Waypoint(np.array([p[0], p[1], carry_z]), q, False)
            # Turn the block onto the one below: the block's yaw in the hand is kept.
            _, bq = self.pose_of(block)
            in_hand = yaw_of(bq) - yaw
            place_yaw = wrap_quarter(below_yaw - in_hand)
            q_place = grasp_quat(place_yaw)
            target = np.array([below_xy[0], below_xy[1], level * SIZE + HALF + RELEASE_GAP])
            yield Waypoint(np.array([target[0], target[1], carry_z]), q_place, False)
            yield Waypoint(target, q_place, True)
            placed, pq = self.pose_of(block)
            below_xy, below_yaw = placed[:2], yaw_of(pq)
            if level + 1 < len(chosen):
                yield Waypoint(np.array([target[0], target[1], carry_z]), q_place, True)


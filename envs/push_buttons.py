"""Push buttons: three spring-loaded push buttons, pressed in a named colour order.

Scene: three buttons on the table, each an open square housing (the fixed root of a
small articulation) with a coloured cylindrical cap on a vertical prismatic joint.
The joint's drive is a spring whose target lies above the joint's upper limit, so the
cap rests preloaded at the top and springs back when let go.

Variations (colour sequence, 50), enumerated deterministically: variation ``i`` pushes
``1 + i % 3`` buttons; its three cap colours are ``COLOR_NAMES[a]``,
``COLOR_NAMES[(a + 7) % 20]`` and ``COLOR_NAMES[(a + 13) % 20]`` with ``a = i % 20``,
and the buttons to push are the first ``1 + i % 3`` of them in that order. Two
variations sharing ``a`` differ in how many buttons they push, so every instruction
is distinct; the offsets keep a button's colour apart from its neighbour in the colour
list, which is often its darker or lighter twin (red/maroon, blue/navy, ...).

Randomisation per episode: the three buttons' positions (at least 12 cm apart) and
yaws, and which position holds which colour.

Success: the named buttons were pressed in the named order, and no other button was
pressed before them. A button counts as pressed when its cap goes down by at least
1 cm (of 1.5 cm travel); the first press of each button is latched, in order, after
every control step, so releasing the cap does not undo it.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch

from mani_skill.utils.registration import register_env

from imanip.envs.geometry import axis_angle_quat
from imanip.envs.skill import SkillEnv, Waypoint, grasp_quat, set_color

from .colors import COLOR_NAMES, COLORS
from .toy_blocks import place, sample_apart

NUM_BUTTONS = 3
NUM_VARIATIONS = 50
ORDINAL_OFFSETS = (0, 7, 13)

HOUSING_HALF = 0.04  # half the housing's side
HOUSING_H = 0.025  # the housing's wall height
FLOOR_H = 0.005
CAP_RADIUS = 0.03
CAP_HALF_H = 0.01
TRAVEL = 0.015
PRESSED = 0.010
# The spring pulls towards this (above the upper limit): a preload holding the cap up.
SPRING_TARGET = -0.02
SPRING_STIFFNESS = 100.0
SPRING_DAMPING = 2.0
CAP_REST_TOP = HOUSING_H + 2 * CAP_HALF_H
ABOVE = 0.07  # the expert's approach height above a cap
PRESS_DEPTH = 0.013
FINGERTIP_BELOW_TCP = 0.01
HOUSING_RGBA = (0.22, 0.22, 0.25, 1.0)

# Every button lies in this box (and within the arm's reach).
X_RANGE = (-0.12, 0.16)
Y_RANGE = (-0.22, 0.22)
MIN_SPACING = 0.12


def _button_colors(variation: int) -> tuple[list[str], int]:
    a = variation % len(COLOR_NAMES)
    names = [COLOR_NAMES[(a + k) % len(COLOR_NAMES)] for k in ORDINAL_OFFSETS]
    return names, 1 + variation % NUM_BUTTONS


def build_button(scene, name: str):
    """A housing (fixed root) with a cap on a prismatic joint sliding down along -z."""
    builder = scene.create_articulation_builder()
    root = builder.create_link_builder()
    root.set_name(f"{name}_housing")
    mat = sapien.render.RenderMaterial(base_color=list(HOUSING_RGBA))
    h, w = HOUSING_HALF, 0.006
    parts = [((0, 0, FLOOR_H / 2), (h, h, FLOOR_H / 2))]
    for s in (-1, 1):
        parts.append(((s * (h - w / 2), 0, HOUSING_H / 2), (w / 2, h, HOUSING_H / 2)))
        parts.append(((0, s * (h - w / 2), HOUSING_H / 2), (h - w, w / 2, HOUSING_H / 2)))
    for center, half in parts:
        root.add_box_collision(pose=sapien.Pose(p=list(center)), half_size=list(half))
        root.add_box_visual(pose=sapien.Pose(p=list(center)), half_size=list(half), material=mat)

    cap = builder.create_link_builder(root)
    cap.set_name(f"{name}_cap")
    cap.set_joint_name(f"{name}_joint")
    # The joint's x axis is the sliding direction; turning x onto -z makes a positive
    # joint position mean "pressed in".
    down = axis_angle_quat([0, 1, 0], np.pi / 2).tolist()
    cap.set_joint_properties(
        "prismatic",
        limits=[[0.0, TRAVEL]],
        pose_in_parent=sapien.Pose(p=[0, 0, HOUSING_H + CAP_HALF_H], q=down),
        pose_in_child=sapien.Pose(p=[0, 0, 0], q=down),
        friction=0.0,
        damping=0.0,
    )
    # A square block inside the round cap collides: SAPIEN's exact cylinder shape turned
    # the simulation to NaN for some poses of a cap resting just above its housing.
    side = CAP_RADIUS / np.sqrt(2)
    cap.add_box_collision(half_size=[side, side, CAP_HALF_H])
    # SAPIEN's cylinders lie along x: stand this one up.
    upright = sapien.Pose(q=axis_angle_quat([0, 1, 0], np.pi / 2).tolist())
    cap.add_cylinder_visual(
        pose=upright,
        radius=CAP_RADIUS,
        half_length=CAP_HALF_H,
        material=sapien.render.RenderMaterial(base_color=[1.0, 1.0, 1.0, 1.0]),
    )
    builder.set_initial_pose(sapien.Pose(p=[0.0, 0.0, 0.0]))
    button = builder.build(name=name, fix_root_link=True)
    joint = button.active_joints[0]
    joint.set_drive_properties(SPRING_STIFFNESS, SPRING_DAMPING)
    joint.set_drive_target(torch.tensor([SPRING_TARGET]))
    return button


@register_env("imanip/PushButtons-v1", max_episode_steps=2000)
class PushButtonsEnv(SkillEnv):
    skill_name = "push_buttons"
    variation_type = "colour"
    # One template per number of buttons to push.
    instruction_templates = (
        "push the {color} button",
        "push the {color} button, then the {color2} button",
        "push the {color} button, then the {color2} button, then the {color3} button",
    )
    horizon = "short"

    @classmethod
    def variations(cls):
        out = []
        for i in range(NUM_VARIATIONS):
            names, count = _button_colors(i)
            out.append(
                dict(
                    count=count,
                    color=names[0],
                    color2=names[1] if count > 1 else None,
                    color3=names[2] if count > 2 else None,
                    button_colors=tuple(names),
                )
            )
        return out

    @classmethod
    def instruction_for(cls, variation: int) -> str:
        params = cls.variations()[variation]
        return cls.instruction_templates[params["count"] - 1].format(**params)

    @staticmethod
    def sequence_of(params: dict) -> list[str]:
        return list(params["button_colors"][: params["count"]])

    def build_scene(self):
        self.buttons = [build_button(self.scene, f"button_{k}") for k in range(NUM_BUTTONS)]
        self.caps = [b.links_map[f"button_{k}_cap"] for k, b in enumerate(self.buttons)]
        self.pressed_order: list[int] = []
        self.targets: list[int] = []

    def initialize(self, params, rng):
        xy = sample_apart(rng, NUM_BUTTONS, X_RANGE, Y_RANGE, MIN_SPACING)
        slots = rng.permutation(NUM_BUTTONS)  # button slots[k] gets colour k
        self.button_colors = [None] * NUM_BUTTONS
        for k, name in enumerate(params["button_colors"]):
            self.button_colors[slots[k]] = name
        for k, button in enumerate(self.buttons):
            place(button, xy[k, 0], xy[k, 1], 0.0, rng.uniform(0, np.pi / 2))
            button.set_qpos(torch.zeros((1, 1)))
            button.set_qvel(torch.zeros((1, 1)))
            set_color(self.caps[k], COLORS[self.button_colors[k]])
        # Button indices to press, in order.
        self.targets = [self.button_colors.index(c) for c in self.sequence_of(params)]
        self.pressed_order = []

    def depressions(self) -> np.ndarray:
        return np.array([float(b.get_qpos()[0, 0]) for b in self.buttons])

    def _after_control_step(self):
        for k, depth in enumerate(self.depressions()):
            if depth >= PRESSED and k not in self.pressed_order:
                self.pressed_order.append(k)

    def evaluate(self):
        n = len(self.targets)
        success = self.pressed_order[:n] == self.targets
        return dict(
            success=self.success_tensor(success),
            num_pressed=torch.tensor([len(self.pressed_order)]),
        )

    def press(self, k: int):
        """Two keyframes: above button ``k``, then down onto its cap far enough to press it."""
        p, _ = self.pose_of(self.buttons[k])
        # Fingers closed make a narrow tip that lands on the cap alone; its yaw is free.
        q = grasp_quat(0.0)
        top = np.array([p[0], p[1], CAP_REST_TOP])
        yield Waypoint(top + [0, 0, ABOVE], q, False)
        # The closed fingertips reach about 1 cm below the tool point.
        yield Waypoint(top - [0, 0, PRESS_DEPTH - FINGERTIP_BELOW_TCP], q, False)

    def expert(self):
        for k in self.targets:
            yield from self.press(k)


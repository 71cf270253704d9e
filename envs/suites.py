"""The suites of the paper, as data."""

from imanip.suite import Suite

#: The ten skills in the paper's order: five base skills, then one new skill per step.
PAPER = Suite(
    "paper",
    (
        "close_jar",
        "open_drawer",
        "sweep_to_dustpan",
        "meat_off_grill",
        "turn_tap",
        "slide_block",
        "put_in_drawer",
        "drag_stick",
        "push_buttons",
        "stack_blocks",
    ),
    base=5,
    description="iManip's RLBench suite rebuilt on ManiSkill3 (B5-5N1 order)",
)

SUITES = {PAPER.name: PAPER}

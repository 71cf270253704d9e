"""The imanip skill suite: ManiSkill3 tasks with variations, instructions and scripted experts."""

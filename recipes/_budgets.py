"""Budget presets shared by the paper-experiment recipes (a recipe may override them)."""

SMOKE = dict(demos=1, base_steps=10, steps=5, batch_size=2, warmup_steps=2, episodes=1, max_keyframes=4)
CPU = dict(demos=20, base_steps=6000, steps=2000, batch_size=4, warmup_steps=200, episodes=25)
PAPER = dict(demos=20, base_steps=100_000, steps=100_000, batch_size=1, lr=0.002, episodes=25, policy="paper")

BUDGETS = {"smoke": SMOKE, "cpu": CPU, "paper": PAPER}

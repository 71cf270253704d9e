"""The paper's twenty colours (RLBench's colour set), as RGBA in [0, 1]."""

COLORS: dict[str, tuple[float, float, float, float]] = {
    "red": (1.0, 0.0, 0.0, 1.0),
    "maroon": (0.5, 0.0, 0.0, 1.0),
    "lime": (0.0, 1.0, 0.0, 1.0),
    "green": (0.0, 0.5, 0.0, 1.0),
    "blue": (0.0, 0.0, 1.0, 1.0),
    "navy": (0.0, 0.0, 0.5, 1.0),
    "yellow": (1.0, 1.0, 0.0, 1.0),
    "cyan": (0.0, 1.0, 1.0, 1.0),
    "magenta": (1.0, 0.0, 1.0, 1.0),
    "silver": (0.75, 0.75, 0.75, 1.0),
    "gray": (0.5, 0.5, 0.5, 1.0),
    "orange": (1.0, 0.5, 0.0, 1.0),
    "olive": (0.5, 0.5, 0.0, 1.0),
    "purple": (0.5, 0.0, 0.5, 1.0),
    "teal": (0.0, 0.5, 0.5, 1.0),
    "azure": (0.0, 0.5, 1.0, 1.0),
    "violet": (0.5, 0.0, 1.0, 1.0),
    "rose": (1.0, 0.0, 0.5, 1.0),
    "black": (0.0, 0.0, 0.0, 1.0),
    "white": (1.0, 1.0, 1.0, 1.0),
}

COLOR_NAMES = tuple(COLORS)


def other_colors(name: str, rng, k: int) -> list[str]:
    """``k`` distinct distractor colours, none equal to ``name``."""
    pool = [c for c in COLOR_NAMES if c != name]
    return [pool[i] for i in rng.choice(len(pool), size=k, replace=False)]

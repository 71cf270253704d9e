"""Confidence intervals for success rates measured on a few episodes.

With 10-25 episodes per rate, a normal-approximation interval leaves [0, 1] and collapses to
a point at 0 % or 100 %; Wilson's score interval does neither.
"""

from __future__ import annotations

import math
from typing import Optional


def wilson_interval(rate: float, episodes: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % (``z`` = 1.96) Wilson score interval of a success ``rate`` over ``episodes``."""
    if episodes <= 0:
        raise ValueError(f"wilson_interval: episodes must be positive, got {episodes}")
    if not 0.0 <= rate <= 1.0:
        raise ValueError(f"wilson_interval: rate must lie in [0, 1], got {rate}")
    n, z2 = float(episodes), z * z
    centre = (rate + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(rate * (1 - rate) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def episodes_of(doc: dict) -> Optional[int]:
    """Episodes behind each success rate of a results document, when it says."""
    n = doc.get("episodes", (doc.get("config") or {}).get("episodes"))
    return int(n) if isinstance(n, (int, float)) and n > 0 else None

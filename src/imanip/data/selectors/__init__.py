"""Exemplar selectors: which samples of a learned skill the replay memory keeps.

Every selector takes the skill's samples' ``keyframe_idx`` and ``episode`` columns, the
per-sample statistics of the trained policy (``loss``: the action loss of each sample;
``features``: the policy's pooled features), and a budget, and returns sample indices.
The budget is ``per_keyframe`` times the number of keyframe indices of the skill, so
all selectors keep memories of the same size and compare fairly.
"""

from .base import ExemplarSelector, SampleStats
from .episode import EpisodeSelector
from .hard import HardSampleSelector
from .herding import HerdingSelector
from .random import RandomSelector
from .reservoir import ReservoirSelector
from .temporal import TemporalReplaySelector, farthest_distance_sampling

SELECTORS = {
    "temporal": TemporalReplaySelector,
    "random": RandomSelector,
    "herding": HerdingSelector,
    "hard": HardSampleSelector,
    "episode": EpisodeSelector,
    "reservoir": ReservoirSelector,
}


def make_selector(name: str, **kwargs) -> ExemplarSelector:
    if name not in SELECTORS:
        raise ValueError(f"unknown selector {name!r}; choose one of {sorted(SELECTORS)}")
    return SELECTORS[name](**kwargs)


__all__ = [
    "ExemplarSelector", "SampleStats", "TemporalReplaySelector", "RandomSelector", "HerdingSelector",
    "HardSampleSelector", "EpisodeSelector", "ReservoirSelector", "SELECTORS", "make_selector",
    "farthest_distance_sampling",
]

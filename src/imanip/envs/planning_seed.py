"""Seed the motion planner's random streams from the episode's seed.

mplib (0.1.x, the version ManiSkill3 pins) exposes no seed. Its randomness comes from two
process-wide C++ streams: the C library's ``rand()``, which draws the random restarts of its
inverse kinematics (pinocchio's random configurations go through Eigen's ``Random``) and,
through them, where RRT-Connect starts and ends; and OMPL's seed generator, from which every
new planner's samplers take their seeds. Left alone, both carry on from whatever the process
planned before, so an episode's plan depends on which episodes the same worker ran earlier:
the same policy on the same seeds scored differently with a different number of workers, and
re-recorded demos differed. Re-seeding both at every reset makes each episode's planning a
function of its own seed.

What stays outside: RRT-Connect's time limit (``rrt_planning_time``) is wall-clock, so a
plan that only just succeeds in time on an idle machine can time out on a loaded one (the
executor counts such searches, :attr:`~imanip.envs.executor.KeyframeExecutor.clock_decided`).

A stream that cannot be found (another libc, an mplib built without its own OMPL) is named
once with a warning: planning then still works, but repeats itself only per process.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import glob
import os
import warnings
from functools import lru_cache
from typing import Callable, Optional

_MASK32 = 0xFFFFFFFF


@lru_cache(maxsize=1)
def _libc_srand() -> Optional[Callable[[int], None]]:
    name = ctypes.util.find_library("c")
    try:
        lib = ctypes.CDLL(name) if name else ctypes.CDLL(None)
        fn = lib.srand
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_uint]
    fn.restype = None
    return fn


@lru_cache(maxsize=1)
def _ompl_set_seed() -> Optional[Callable[[int], None]]:
    # ompl::RNG::setSeed(std::uint_fast32_t), a static function; mplib's wheels bundle OMPL
    # in mplib.libs/, other builds may link it elsewhere (then the global namespace has it).
    symbol = "_ZN4ompl3RNG7setSeedEm"
    candidates = []
    try:
        import mplib

        root = os.path.dirname(os.path.dirname(mplib.__file__))
        candidates = sorted(glob.glob(os.path.join(root, "mplib.libs", "libompl*.so*")))
    except ImportError:
        return None
    for path in candidates + [None]:
        try:
            fn = getattr(ctypes.CDLL(path), symbol)
        except (OSError, AttributeError):
            continue
        fn.argtypes = [ctypes.c_ulong]
        fn.restype = None
        return fn
    return None


def seedable_streams() -> dict:
    """Which of the planner's streams this process can seed (``libc``, ``ompl``)."""
    return dict(libc=_libc_srand() is not None, ompl=_ompl_set_seed() is not None)


@lru_cache(maxsize=None)
def _warn_unseedable(stream: str) -> None:
    what = {"libc": "the C library's srand (the IK restarts' stream)",
            "ompl": "OMPL's RNG::setSeed (RRT-Connect's samplers)"}[stream]
    warnings.warn(f"planning seed: {what} was not found, so episodes' plans depend on what this process planned "
                  f"before (outcomes may differ with the number of workers)", RuntimeWarning, stacklevel=3)


def seed_planning(seed: int) -> None:
    """Seed the inverse kinematics' and the planner's streams from ``seed``."""
    seed = int(seed) & _MASK32
    srand = _libc_srand()
    if srand is not None:
        srand(seed)
    else:
        _warn_unseedable("libc")
    ompl = _ompl_set_seed()
    if ompl is None:
        _warn_unseedable("ompl")
    else:
        # OMPL refuses a seed of 0 (it warns and uses 1); keep distinct seeds distinct.
        ompl(seed + 1)

"""The TorchRL side of the simulator: environment adapter, camera, executor."""

from .camera import CameraSpec, depth_to_points
from .executor import KeyframeExecutor, MoveResult
from .scene import SceneBounds

__all__ = ["CameraSpec", "SceneBounds", "depth_to_points", "KeyframeExecutor", "MoveResult", "ManiSkillEnv"]


def __getattr__(name):
    # The adapter imports torchrl and the simulator; load it only when asked for.
    if name == "ManiSkillEnv":
        from .maniskill_env import ManiSkillEnv

        return ManiSkillEnv
    raise AttributeError(name)

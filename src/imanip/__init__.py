"""imanip: skill-incremental learning for robotic manipulation.

The library is organised by concept: ``imanip.envs`` (the TorchRL side of the
simulator), ``imanip.models`` (the voxel policy), ``imanip.objectives`` (losses),
``imanip.data`` and ``imanip.continual`` (memory, selectors, the learner).
Importing the top-level package is cheap: nothing heavy is imported here.
"""

__version__ = "0.1.0"

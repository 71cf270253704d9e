"""The voxel policy: pure torch and TensorDict code, independent of any simulator.

Point clouds are voxelised (:mod:`.voxelizer`), encoded by a 3D UNet
(:mod:`.voxel_encoder`), split into patch tokens (:mod:`.patching`), fused with
language (:mod:`.language`) and proprioception (:mod:`.proprio_encoder`) in the
Extendable PerceiverIO (:mod:`.perceiver`, :mod:`.attention`, :mod:`.extendable`), and
decoded into translation, rotation (:mod:`.rotation`), gripper and collision logits
(:mod:`.decoder`). :mod:`.policy` assembles it; :mod:`.actions` maps keyframes to and
from the discrete targets; :mod:`.wrapper` is the base of the evaluation wrappers
(:mod:`imanip.evaluation.ensemble`, :mod:`imanip.evaluation.guidance`).
"""

from .actions import Q_KEYS, as_env_action, decode_action, encode_keyframe_action
from .attention import Attention, FeedForward
from .config import DEFAULT_SCENE_BOUNDS, PolicyConfig
from .decoder import ActionDecoder, SpatialSoftmax3d
from .extendable import ExtendableLinear
from .language import (
    ClipLanguageEncoder,
    LanguageEncoder,
    SentenceTransformerLanguageEncoder,
    TokenEmbeddingLanguageEncoder,
    simple_tokenize,
)
from .patching import PatchEmbed3d, tokens_to_grid
from .perceiver import ExtendablePerceiverIO
from .policy import PARAMETER_GROUPS, VoxelPolicy, VoxelPolicyModule, build_language_encoder
from .proprio_encoder import ProprioEncoder
from .rotation import (
    bins_to_quaternion,
    euler_xyz_to_quaternion,
    normalize_quaternion,
    quaternion_geodesic_deg,
    quaternion_multiply,
    quaternion_to_bins,
    quaternion_to_euler_xyz,
    quaternion_to_matrix,
    yaw_quaternion,
)
from .voxel_encoder import VoxelUNet3D
from .voxelizer import (
    NUM_VOXEL_CHANNELS,
    VOXEL_CHANNELS,
    Voxelizer,
    point_to_voxel_index,
    points_in_bounds,
    voxel_index_to_point,
    voxelize,
)
from .wrapper import PolicyWrapper

__all__ = [
    "ActionDecoder",
    "Attention",
    "ClipLanguageEncoder",
    "DEFAULT_SCENE_BOUNDS",
    "ExtendableLinear",
    "ExtendablePerceiverIO",
    "FeedForward",
    "LanguageEncoder",
    "PolicyWrapper",
    "NUM_VOXEL_CHANNELS",
    "PARAMETER_GROUPS",
    "PatchEmbed3d",
    "PolicyConfig",
    "ProprioEncoder",
    "Q_KEYS",
    "SentenceTransformerLanguageEncoder",
    "SpatialSoftmax3d",
    "TokenEmbeddingLanguageEncoder",
    "VOXEL_CHANNELS",
    "VoxelPolicy",
    "VoxelPolicyModule",
    "VoxelUNet3D",
    "Voxelizer",
    "as_env_action",
    "bins_to_quaternion",
    "build_language_encoder",
    "decode_action",
    "encode_keyframe_action",
    "euler_xyz_to_quaternion",
    "normalize_quaternion",
    "point_to_voxel_index",
    "points_in_bounds",
    "quaternion_geodesic_deg",
    "quaternion_multiply",
    "quaternion_to_bins",
    "quaternion_to_euler_xyz",
    "quaternion_to_matrix",
    "simple_tokenize",
    "tokens_to_grid",
    "voxel_index_to_point",
    "voxelize",
    "yaw_quaternion",
]

"""Small keyframe datasets in the recorded layout, for tests that need no simulator."""

import torch
from tensordict import TensorDict

from imanip.data.dataset import KeyframeDataset


def synthetic_dataset(n=8, seed=0, skill="toy"):
    """Keyframe samples in the recorded layout: a bright box on a floor, seen from above."""
    g = torch.Generator().manual_seed(seed)
    h = w = 16
    depth = torch.full((n, 1, h, w), 0.5)
    k = torch.tensor([[16.0, 0, 8], [0, 16.0, 8], [0, 0, 1]]).expand(n, 3, 3).clone()
    # camera 0.5 m above the origin, looking down (OpenCV axes: z forward = world -z)
    cam2world = torch.tensor([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0.5], [0, 0, 0, 1]]).expand(n, 4, 4).clone()
    rgb = torch.randint(0, 255, (n, 3, h, w), generator=g, dtype=torch.uint8)
    pos = torch.rand(n, 3, generator=g) * 0.3 - 0.15
    pos[:, 2] = 0.1
    data = TensorDict(
        {
            "obs": {"rgb": rgb, "depth": depth, "intrinsics": k, "extrinsics": cam2world, "low_dim": torch.zeros(n, 7)},
            "action": {
                "position": pos,
                "quaternion": torch.tensor([[0.0, 1, 0, 0]]).expand(n, 4).clone(),
                "trans_idx": torch.zeros(n, 3, dtype=torch.long),
                "rot_idx": torch.zeros(n, 3, dtype=torch.long),
                "grip": torch.randint(0, 2, (n,), generator=g),
                "collision": torch.ones(n, dtype=torch.long),
            },
            "episode": torch.zeros(n, dtype=torch.long),
            "keyframe_idx": torch.arange(n) % 4,
            "variation": torch.zeros(n, dtype=torch.long),
        },
        [n],
    )
    from imanip.models.rotation import quaternion_to_bins

    data["action", "rot_idx"] = quaternion_to_bins(data["action", "quaternion"]).long()
    return KeyframeDataset(data, {"skill": skill, "instructions": [f"do the {skill} task"], "bounds": [-0.32, -0.32, -0.01, 0.32, 0.32, 0.63]})


def grounded_dataset(n=8, seed=0, skill="toy"):
    """:func:`synthetic_dataset` as two episodes asked for by two instructions, every sample a
    keyframe observation: what the offline probe's instruction-grounding numbers need."""
    ds = synthetic_dataset(n=n, seed=seed, skill=skill)
    ds.data["episode"] = torch.arange(n) // (n // 2)
    ds.data["is_keyframe_obs"] = torch.ones(n, dtype=torch.bool)
    ds.meta["instructions"] = [f"do the {skill} task", f"undo the {skill} task"]
    return ds

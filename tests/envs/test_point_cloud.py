import numpy as np
import pytest
import torch

from imanip.envs import ManiSkillEnv, depth_to_points

pytestmark = pytest.mark.sim


def test_depth_to_points_recovers_the_cube(simulator):
    """Back-projected cube pixels lie on the cube: its centre within 1 cm."""
    env = ManiSkillEnv("PickCube-v1", obs_mode="rgbd", seed=3)
    td = env.reset()
    cam = env._camera_sensor()
    seg = cam.get_obs(rgb=False, depth=False, position=False, segmentation=True)["segmentation"][0, ..., 0]
    cube = env.base.cube
    mask = seg == int(cube._objs[0].per_scene_id)
    assert mask.sum() > 20, "the cube must be visible from the default camera"
    pts, valid = depth_to_points(td["depth"], td["intrinsics"], td["extrinsics"])
    cube_pts = pts[mask & valid].numpy()
    centre = cube.pose.p[0].numpy()
    half = float(env.base.cube_half_size)
    # Every visible cube point is on the cube's surface (within 1 cm of its box) ...
    assert np.all(np.abs(cube_pts - centre) <= half + 0.01)
    # ... and the visible faces put its top at the right height and its centre in place.
    assert abs(cube_pts[:, 2].max() - (centre[2] + half)) < 0.01
    assert np.linalg.norm(cube_pts[:, :2].mean(0) - centre[:2]) < 0.01 + half
    env.close()


def test_depth_to_points_on_a_synthetic_plane():
    k = torch.tensor([[50.0, 0, 32], [0, 50.0, 32], [0, 0, 1]])
    depth = torch.full((1, 64, 64), 2.0)
    pts, valid = depth_to_points(depth, k, torch.eye(4))
    assert valid.all()
    assert torch.allclose(pts[..., 2], torch.full((64, 64), 2.0))
    # The pixel whose centre is the principal point looks straight down the axis.
    assert torch.allclose(pts[31, 31, :2], torch.tensor([-0.5 / 50 * 2, -0.5 / 50 * 2]), atol=1e-6)
    depth[0, 0, 0] = 0
    _, valid = depth_to_points(depth, k, torch.eye(4))
    assert not valid[0, 0] and valid.sum() == 64 * 64 - 1


def test_depth_to_points_rejects_bad_matrices():
    with pytest.raises(ValueError, match="intrinsics"):
        depth_to_points(torch.ones(4, 4), torch.eye(4), torch.eye(4))

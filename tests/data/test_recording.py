import json
import subprocess
import sys

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def recorded(simulator, tmp_path_factory):
    from imanip.data.dataset import KeyframeDataset
    from imanip.data.recording import record_skill

    samples, meta, stats = record_skill("open_drawer", 2, seed=0)
    path = tmp_path_factory.mktemp("ds") / "open_drawer"
    KeyframeDataset(samples, meta).save(path)
    return path, samples, meta, stats


def test_only_successful_demos_are_kept(recorded):
    _, samples, meta, stats = recorded
    assert stats.succeeded == 2 and meta["episodes"] == 2
    assert set(samples["episode"].tolist()) == {0, 1}
    assert meta["waypoint_agreement"] == 1.0
    for keys in meta["keyframes"]:
        assert 3 <= len(keys) <= 8
    # every episode has a sample per keyframe index, plus augmentation frames
    for e in range(2):
        idx = samples["keyframe_idx"][samples["episode"] == e]
        assert set(idx.tolist()) == set(range(len(meta["keyframes"][e])))
    assert (~samples["is_keyframe_obs"]).any(), "demo augmentation frames are stored"


def test_dataset_reloads_without_the_simulator(recorded):
    path, samples, _, _ = recorded
    code = f"""
import sys, json
for mod in ("sapien", "mani_skill", "mplib"):
    sys.modules[mod] = None  # importing any of them now fails
from imanip.data.dataset import KeyframeDataset
ds = KeyframeDataset.load({str(path)!r})
print(json.dumps(dict(n=len(ds), skill=ds.skill, instr=ds.instructions_for(ds.data["episode"][:1]),
                      rgb=int(ds.data["obs", "rgb"].sum()))))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout.strip().splitlines()[-1])
    assert data["n"] == len(samples) and data["skill"] == "open_drawer"
    assert data["instr"][0].startswith("open the ")
    assert data["rgb"] == int(samples["obs", "rgb"].sum())


def test_discrete_actions_decode_to_the_keyframe_poses(recorded):
    from imanip.data.dataset import KeyframeDataset
    from imanip.models.rotation import bins_to_quaternion, quaternion_geodesic_deg
    from imanip.models.voxelizer import voxel_index_to_point

    path, _, meta, _ = recorded
    ds = KeyframeDataset.load(path)
    a = ds.data["action"]
    bounds = meta["bounds"]
    voxel = (bounds[3] - bounds[0]) / meta["voxel_size"]
    pos = voxel_index_to_point(a["trans_idx"], bounds, meta["voxel_size"])
    err = (pos - a["position"]).norm(dim=-1)
    assert err.max() <= voxel, f"translation decodes within one voxel ({voxel:.4f} m), worst {err.max():.4f}"
    q = bins_to_quaternion(a["rot_idx"])
    assert quaternion_geodesic_deg(q, a["quaternion"]).max() <= 5.0


def test_stored_first_frame_is_the_reset_observation(recorded):
    """Re-rendering from a restored simulator state reproduces what the camera saw."""
    from tensordict import TensorDict

    import imanip_envs
    from imanip.envs import ManiSkillEnv

    _, samples, meta, _ = recorded
    env = ManiSkillEnv(imanip_envs.env_id("open_drawer"), obs_mode="rgbd", action_mode="keyframe")
    td = env.reset(TensorDict({"seed": torch.tensor(meta["seeds"][0])}, []))
    first = samples[(samples["episode"] == 0) & (samples["frame"] == 0)][0]
    diff = (td["rgb"].float() - first["obs", "rgb"].float()).abs().mean()
    assert diff < 2.0, diff
    assert torch.allclose(td["depth"], first["obs", "depth"], atol=2e-3)
    np.testing.assert_allclose(td["low_dim"][:6].numpy(), first["obs", "low_dim"][:6].numpy(), atol=1e-4)
    env.close()


def test_labels_are_the_experts_commands_and_replay_solves_every_demo(recorded):
    """Executing a demo's keyframe labels open loop, on its own seed, solves its task."""
    from imanip.data.dataset import KeyframeDataset
    from imanip.evaluation.demo_replay import episode_actions, replay_dataset

    path, _, meta, _ = recorded
    assert meta["keyframe_source"] == "waypoints"
    ds = KeyframeDataset.load(path)
    for e in range(2):
        assert episode_actions(ds, e).shape == (len(meta["keyframes"][e]), 9)
    result = replay_dataset(ds)
    assert result["per_episode"] == [True, True], result


def test_heuristic_keyframes_label_the_measured_pose(simulator):
    import imanip_envs
    from imanip.data.recording import keyframe_targets, run_expert_dense
    from imanip.envs import ManiSkillEnv

    env = ManiSkillEnv(imanip_envs.env_id("open_drawer"), obs_mode="state", action_mode="keyframe")
    ok, traj, _ = run_expert_dense(env, 0)
    env.close()
    assert ok
    keys, targets = keyframe_targets(traj, "heuristic")
    a = traj.arrays()
    for k, (pos, quat, grip, _) in zip(keys, targets):
        np.testing.assert_allclose(pos, a["tcp_position"][k])
        assert grip == bool(a["gripper_open"][k])
    wp_keys, wp_targets = keyframe_targets(traj, "waypoints")
    assert wp_keys == traj.waypoint_ends and len(wp_targets) == len(wp_keys)
    with pytest.raises(ValueError, match="keyframe source"):
        keyframe_targets(traj, "velocity")


@pytest.mark.slow
def test_worker_processes_record_the_same_demos(recorded):
    from imanip.data.recording import record_skill

    _, samples, meta, _ = recorded
    par, par_meta, stats = record_skill("open_drawer", 2, seed=0, workers=2)
    assert par_meta["seeds"] == meta["seeds"] and par_meta["keyframes"] == meta["keyframes"]
    assert stats.attempted == 2 and torch.equal(par["episode"], samples["episode"])
    # Planning is seeded per episode: another process records the very same samples.
    for key in samples.keys(include_nested=True, leaves_only=True):
        assert torch.equal(par[key], samples[key]), key


def test_replay_command(recorded, capsys):
    from imanip.cli import main

    path, _, _, _ = recorded
    assert main(["replay", str(path), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rows[0]["skill"] == "open_drawer" and rows[0]["success"] == 1.0
    assert main(["replay", str(path.parent / "missing")]) == 1


def test_a_scene_recorded_in_several_variations_keeps_its_layout(recorded):
    from imanip.data.recording import record_skill

    _, samples, meta, _ = recorded
    paired, paired_meta, stats = record_skill("open_drawer", 2, seed=0, augment_every=0, variations_per_scene=2)
    # seed 0 in the variation it draws (the unpaired recording's first demo), then the next one
    assert paired_meta["seeds"] == [0, 0] and stats.attempted == 2
    assert paired_meta["variations"] == [meta["variations"][0], (meta["variations"][0] + 1) % 3]
    assert paired_meta["instructions"][0] == meta["instructions"][0]
    assert paired_meta["instructions"][1] != paired_meta["instructions"][0]
    first = [paired[paired["episode"] == e][0] for e in (0, 1)]
    # the same cabinet in the same place: the reset images agree, the targets do not
    assert (first[0]["obs", "depth"] - first[1]["obs", "depth"]).abs().max() < 1e-4
    assert not torch.equal(first[0]["action", "trans_idx"], first[1]["action", "trans_idx"])
    with pytest.raises(ValueError, match="variations_per_scene"):
        record_skill("open_drawer", 1, variations_per_scene=0)


def test_cycled_variations_name_seed_mod_count_on_the_seeds_own_layout(recorded):
    from imanip.data.recording import record_skill

    _, samples, meta, _ = recorded
    cycled, cycled_meta, _ = record_skill("open_drawer", 2, seed=2, augment_every=0, variation_order="cycled")
    # open_drawer has 3 drawers (bottom, middle, top): seeds 2 and 3 name the top one, then the bottom one
    assert cycled_meta["seeds"] == [2, 3] and cycled_meta["variations"] == [2, 0]
    assert cycled_meta["variation_order"] == "cycled" and meta["variation_order"] == "drawn"
    with pytest.raises(ValueError, match="variation_order must be one of"):
        record_skill("open_drawer", 1, variation_order="balanced")

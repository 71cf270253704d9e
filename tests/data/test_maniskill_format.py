"""Demos in ManiSkill's trajectory format: written, read back, and accepted by ManiSkill's replay."""

import json

import h5py
import numpy as np
import pytest
import torch

from imanip.data.maniskill_format import read_trajectories, write_trajectories
from imanip.files import DataFileError


def _episode(steps=4, seed=3):
    rng = np.random.default_rng(seed)
    states = dict(actors=dict(cube=rng.normal(size=(steps + 1, 13))),
                  articulations=dict(panda=rng.normal(size=(steps + 1, 31))))
    return dict(
        seed=seed, variation=1, control_mode="pd_joint_pos",
        actions=rng.normal(size=(steps, 8)).astype(np.float32),
        success=np.arange(steps) == steps - 1, env_states=states,
        gripper_open=np.ones(steps + 1, dtype=bool), ignore_collision=np.ones(steps + 1, dtype=bool),
        keyframes=np.array([1, steps]), target_position=rng.normal(size=(2, 3)),
        target_quaternion=rng.normal(size=(2, 4)), target_gripper_open=np.array([True, False]),
        target_ignore_collision=np.array([True, True]),
    )


INFO = dict(env_id="imanip/TurnTap-v1", env_kwargs=dict(obs_mode="state", control_mode="pd_joint_pos"),
            max_episode_steps=2000)


def test_written_file_has_maniskills_layout_and_reads_back(tmp_path):
    eps = [_episode(4, 3), _episode(6, 4)]
    path = write_trajectories(tmp_path / "demos.h5", eps, INFO)
    doc = json.loads((tmp_path / "demos.json").read_text())
    assert doc["env_info"] == INFO and doc["source_type"] == "motionplanning"
    assert [e["episode_seed"] for e in doc["episodes"]] == [3, 4]
    assert doc["episodes"][1]["reset_kwargs"] == dict(seed=4, options=dict(variation=1))
    assert doc["episodes"][1]["elapsed_steps"] == 6 and doc["episodes"][1]["success"] is True
    with h5py.File(path) as f:
        g = f["traj_1"]
        assert g["actions"].shape == (6, 8) and g["actions"].dtype == np.float32
        assert g["env_states/articulations/panda"].shape == (7, 31)
        assert g["terminated"].dtype == bool and g["truncated"].shape == (6,)
    _, back = read_trajectories(path)
    np.testing.assert_array_equal(back[1]["actions"], eps[1]["actions"])
    np.testing.assert_array_equal(back[0]["env_states"]["actors"]["cube"], eps[0]["env_states"]["actors"]["cube"])
    np.testing.assert_array_equal(back[0]["imanip"]["keyframes"], [1, 4])


def test_nothing_is_overwritten_and_damaged_files_are_named(tmp_path):
    path = write_trajectories(tmp_path / "demos.h5", [_episode()], INFO)
    with pytest.raises(FileExistsError, match="overwrite"):
        write_trajectories(path, [_episode()], INFO)
    write_trajectories(path, [_episode(5)], INFO, overwrite=True)
    assert read_trajectories(path)[1][0]["actions"].shape == (5, 8)

    with h5py.File(path, "a") as f:  # states one step short of the actions
        del f["traj_0/env_states/actors/cube"]
        f["traj_0/env_states/actors/cube"] = np.zeros((3, 13))
    with pytest.raises(DataFileError, match="env_states of lengths"):
        read_trajectories(path)
    with h5py.File(path, "a") as f:
        del f["traj_0/env_states"]
    with pytest.raises(DataFileError, match="no env_states"):
        read_trajectories(path)
    (tmp_path / "demos.json").unlink()
    with pytest.raises(FileNotFoundError, match="demos.json"):
        read_trajectories(path)
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5")
    (tmp_path / "bad.json").write_text(json.dumps(dict(env_info={}, episodes=[])))
    with pytest.raises(DataFileError, match="not an HDF5 file"):
        read_trajectories(bad)


@pytest.mark.slow
@pytest.mark.sim
def test_one_demo_round_trips_and_manisKills_replay_accepts_it(simulator, tmp_path, capsys):
    from mani_skill.trajectory import replay_trajectory

    from imanip.data.trajectory_import import trajectories_to_dataset
    from imanip.data.recording import record_skill

    samples, meta, stats = record_skill("turn_tap", 1, seed=0, augment_every=0, trajectories=True)
    path = write_trajectories(tmp_path / "turn_tap.h5", stats.trajectories, stats.env_info)
    doc = json.loads(path.with_suffix(".json").read_text())
    assert doc["env_info"]["env_id"] == meta["env_id"]
    assert doc["env_info"]["env_kwargs"]["control_mode"] == "pd_joint_pos"

    back, back_meta = trajectories_to_dataset(path, augment_every=0)
    assert back_meta["keyframes"] == meta["keyframes"] and back_meta["instructions"] == meta["instructions"]
    assert back.shape == samples.shape
    for key in samples.keys(True, True):
        a, b = samples.get(key), back.get(key)
        if a.dtype.is_floating_point:
            torch.testing.assert_close(b, a, atol=1e-5, rtol=0, msg=f"{key} differs after the round trip")
        else:
            assert torch.equal(a, b), f"{key} differs after the round trip"

    # ManiSkill's own tool replays the joint commands (no states set) to the task's success.
    capsys.readouterr()
    replay_trajectory.main(replay_trajectory.parse_args(["--traj-path", str(path)]))
    assert "1/1=100.00%" in capsys.readouterr().out

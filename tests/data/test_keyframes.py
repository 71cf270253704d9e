import numpy as np

from imanip.data.keyframes import discover_keyframes, merge_static_keyframes


def _moving(n, j=7):
    return np.ones((n, j))


def test_gripper_toggle_and_last_frame_are_keyframes():
    g = np.array([1] * 10 + [0] * 10, dtype=bool)
    v = _moving(20)
    assert discover_keyframes(g, v) == [10, 19]


def test_a_stop_is_a_keyframe_and_the_buffer_blocks_the_next_four_frames():
    g = np.ones(30, dtype=bool)
    v = _moving(30)
    v[10:17] = 0.0  # at rest for seven frames
    keys = discover_keyframes(g, v)
    assert keys[0] == 10
    # the next stop may only count five frames later (buffer of four)
    assert 11 not in keys and 14 not in keys and keys[1] == 15
    assert keys[-1] == 29


def test_stop_needs_a_steady_gripper():
    g = np.ones(20, dtype=bool)
    g[11:] = False
    v = _moving(20)
    v[10] = 0.0  # the arm rests one frame before the gripper toggles
    assert discover_keyframes(g, v) == [11, 19]


def test_penultimate_frame_is_never_a_stop_and_consecutive_last_pair_is_merged():
    g = np.ones(12, dtype=bool)
    v = _moving(12)
    v[10] = 0.0  # penultimate frame at rest: not a stop
    assert discover_keyframes(g, v) == [11]
    v = _moving(12)
    g = np.ones(12, dtype=bool)
    g[10:] = False  # toggles at the penultimate frame: keyframes 10 and 11 are consecutive
    assert discover_keyframes(g, v) == [11]


def test_velocity_tolerance():
    g = np.ones(20, dtype=bool)
    v = _moving(20)
    v[8] = 0.09
    assert 8 in discover_keyframes(g, v, delta=0.1)
    assert 8 not in discover_keyframes(g, v, delta=0.05)


def test_bad_shapes_are_named():
    import pytest

    with pytest.raises(ValueError, match="joint_velocities"):
        discover_keyframes(np.ones(5), np.ones((4, 7)))


def test_merge_folds_settling_and_drops_the_start_pose():
    pos = np.zeros((10, 3))
    quat = np.tile([1.0, 0, 0, 0], (10, 1))
    g = np.ones(10, dtype=bool)
    pos[4:] = [0.1, 0, 0]
    pos[5:] = [0.102, 0, 0]  # settling 2 mm further
    g[8:] = False
    # frame 2: still at the start pose; 4 and 5: one move; 8: gripper closes; 9: fingers shut
    assert merge_static_keyframes([2, 4, 5, 8, 9], pos, quat, g) == [5, 9]

"""The drape-repeatability measures (`s2g_jax.sim.drape`) against float64 NumPy."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from s2g_jax.sim.drape import achieved_poses, commanded_poses, dressed_features, gap_modes


def _move(p, off):
    c, s = np.cos(off[2]), np.sin(off[2])
    return p @ np.array([[c, -s], [s, c]]).T + off[:2]


@settings(deadline=None, max_examples=30)
@given(st.integers(0, 2**31 - 1))
def test_commanded_pose_composes_the_two_offsets(seed):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.3, 0.3, (6, 2))
    ref = np.concatenate([rng.uniform(-0.05, 0.05, 2), rng.uniform(-0.2, 0.2, 1)])
    offs = np.concatenate([rng.uniform(-0.05, 0.05, (4, 2)), rng.uniform(-3, 3, (4, 1))], 1)
    rel = commanded_poses(offs, ref)
    for off, r in zip(offs, rel, strict=True):
        # dressed at off == dressed at ref, then moved by the relative pose
        np.testing.assert_allclose(_move(_move(pts, ref), r), _move(pts, off), atol=1e-12)
        assert -np.pi < r[2] <= np.pi


@settings(deadline=None, max_examples=20)
@given(st.integers(0, 2**31 - 1))
def test_achieved_pose_recovers_a_rigid_motion_of_the_print_points(seed):
    rng = np.random.default_rng(seed)
    ref = np.concatenate([rng.uniform(-0.2, 0.2, (4, 2)), rng.uniform(-0.01, 0.01, (4, 1))], 1)
    poses = np.concatenate([rng.uniform(-0.05, 0.05, (3, 2)), rng.uniform(-0.5, 0.5, (3, 1))], 1)
    feats = np.stack(
        [np.concatenate([_move(ref[:, :2], q), ref[:, 2:] + 0.01], 1) for q in poses]
    )  # z plays no part
    got = np.asarray(achieved_poses(feats.astype(np.float32), ref.astype(np.float32)))
    np.testing.assert_allclose(got[:, :2], poses[:, :2], atol=2e-5)
    np.testing.assert_allclose(got[:, 2], poses[:, 2], atol=2e-4)


def test_achieved_pose_of_collapsed_points_is_zero_not_nan():
    got = np.asarray(achieved_poses(np.zeros((2, 4, 3), np.float32), np.zeros((4, 3), np.float32)))
    assert np.all(np.isfinite(got)) and np.all(np.abs(got[:, 2]) < 1e-7)


@settings(deadline=None, max_examples=40)
@given(st.lists(st.floats(-0.1, 0.1), max_size=12), st.floats(0.001, 0.05))
def test_gap_modes_match_brute_force(values, gap):
    v = np.asarray(values, np.float64)
    labels = gap_modes(v, gap)
    assert labels.shape == v.shape
    for i in range(v.size):
        for j in range(v.size):
            lo, hi = sorted((v[i], v[j]))
            between = np.sort(v[(v >= lo) & (v <= hi)])
            # same group exactly when no gap wider than `gap` lies between them
            joined = between.size < 2 or np.all(np.diff(between) <= gap)
            assert (labels[i] == labels[j]) == joined
    if v.size:  # labels count up with the values
        assert labels[np.argmin(v)] == 0 and labels.max() == len(np.unique(labels)) - 1


def test_dressed_features_refuses_bad_offsets():
    from s2g_jax.sim.closed_loop import AlignmentSetup

    setup = AlignmentSetup()
    with pytest.raises(ValueError, match=r"\(K, 3\)"):
        dressed_features(setup, np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"\(K, 3\)"):
        dressed_features(setup, np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        dressed_features(setup, np.array([[np.nan, 0.0, 0.0]]))


def test_dressing_at_the_taught_offset_gives_the_taught_print_points(taught_features, tiny_setup):
    setup = tiny_setup()
    goal, offset = taught_features(setup)
    feats = dressed_features(setup, np.stack([offset, offset + np.array([0.01, 0.0, 0.0])]))
    assert feats.shape == (2, 4, 3) and np.all(np.isfinite(feats))
    # Another batch is another program: equal up to what rounding does in 16 steps.
    np.testing.assert_allclose(feats[0], goal, atol=1e-3)
    pose = np.asarray(achieved_poses(feats, goal))
    assert np.all(np.abs(pose[0]) < [1e-3, 1e-3, 1e-2])
    assert abs(pose[1, 0] - 0.01) < 0.005  # a short drape follows a 1 cm shift

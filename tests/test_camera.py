import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from s2g_jax.geometry import (
    backproject_depth,
    backproject_segments,
    compact,
    fuse_point_clouds,
    fuse_segments,
    look_at,
    make_camera,
    project,
    stack_cameras,
)


def random_camera(rng, h=48, w=64):
    f = rng.uniform(200, 600)
    K = np.array(
        [[f, 0, w / 2 + rng.uniform(-3, 3)], [0, f * rng.uniform(0.95, 1.05), h / 2], [0, 0, 1]]
    )
    R = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    t = rng.uniform(-1, 1, 3)
    return make_camera(K, R, t), K, R, t


def points_in_front(rng, R, t, n, zmin=0.5, zmax=3.0):
    pc = np.stack(
        [rng.uniform(-0.5, 0.5, n), rng.uniform(-0.4, 0.4, n), rng.uniform(zmin, zmax, n)], 1
    )
    return pc @ R.T + t  # camera -> world


@given(st.integers(0, 2**31 - 1))
def test_project_matches_opencv(seed):
    rng = np.random.default_rng(seed)
    cam, K, R, t = random_camera(rng)
    pw = points_in_front(rng, R, t, 50)
    rvec, _ = cv2.Rodrigues(R.T)
    tvec = -R.T @ t
    ref, _ = cv2.projectPoints(pw.reshape(-1, 1, 3), rvec, tvec, K, None)
    uv, z = project(cam, jnp.asarray(pw, jnp.float32))
    np.testing.assert_allclose(np.asarray(uv), ref[:, 0], atol=2e-3)
    np.testing.assert_allclose(np.asarray(z), ((pw - t) @ R)[:, 2], rtol=1e-5)


@given(st.integers(0, 2**31 - 1))
def test_backproject_matches_float64_reference_and_round_trips(seed):
    rng = np.random.default_rng(seed)
    h, w = 48, 64
    cam, K, R, t = random_camera(rng, h, w)
    depth = rng.uniform(0.5, 3.0, (h, w))
    pts, ok = backproject_depth(cam, jnp.asarray(depth, jnp.float32))
    assert bool(jnp.all(ok))
    v, u = np.mgrid[0:h, 0:w]
    rays = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(h * w)])
    ref = (R @ (rays * depth.ravel())).T + t
    np.testing.assert_allclose(np.asarray(pts), ref, atol=2e-5 * 3)
    uv, _ = project(cam, pts)
    np.testing.assert_allclose(np.asarray(uv), np.stack([u.ravel(), v.ravel()], 1), atol=1e-3)


def test_round_trip_float64_within_a_tenth_millipixel(rng):
    with jax.enable_x64(True):
        cam, _K, _R, _t = random_camera(rng, 480, 640)
        cam = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), cam)
        depth = jnp.asarray(rng.uniform(0.3, 4.0, (480, 640)), jnp.float64)
        pts, ok = backproject_depth(cam, depth)
        uv, _ = project(cam, pts)
        v, u = np.mgrid[0:480, 0:640]
        err = np.abs(np.asarray(uv) - np.stack([u.ravel(), v.ravel()], 1)).max()
    assert bool(jnp.all(ok)) and err < 1e-4


def test_bad_depth_gives_no_point(rng):
    cam, *_ = random_camera(rng, 4, 5)
    depth = np.full((4, 5), 1.0, np.float32)
    bad = [(0, 0, 0.0), (0, 1, -1.0), (1, 2, np.nan), (2, 3, np.inf), (3, 4, 100.0), (3, 0, 0.01)]
    for r, c, d in bad:
        depth[r, c] = d
    mask = np.ones((4, 5), bool)
    mask[1, 1] = False
    pts, ok = backproject_depth(cam, jnp.asarray(depth), jnp.asarray(mask))
    ok = np.asarray(ok).reshape(4, 5)
    assert ok.sum() == 20 - len(bad) - 1
    for r, c, _ in bad:
        assert not ok[r, c]
    assert not ok[1, 1]
    assert np.all(np.isfinite(np.asarray(pts)))
    centre = np.asarray(cam.t)
    good = np.asarray(pts)[ok.ravel()]
    assert np.min(np.linalg.norm(good - centre, axis=1)) > 0.5


def test_fusion_counts_subsamples_and_handles_empty(rng):
    cams = [random_camera(rng, 8, 10)[0] for _ in range(3)]
    cs = stack_cameras(cams)
    depths = jnp.asarray(rng.uniform(0.5, 2.0, (3, 8, 10)), jnp.float32)
    masks = jnp.asarray(rng.random((3, 8, 10)) < 0.5)
    n_valid = int(masks.sum())
    pts, m = fuse_point_clouds(cs, depths, masks, 512)
    assert int(m.sum()) == n_valid
    ref = np.concatenate(
        [
            np.asarray(backproject_depth(c, d, k)[0])[np.asarray(k).ravel()]
            for c, d, k in zip(cams, depths, masks, strict=True)
        ]
    )
    np.testing.assert_allclose(np.asarray(pts)[np.asarray(m)], ref, atol=1e-6)
    sub, sm = fuse_point_clouds(cs, depths, masks, 20, key=jax.random.PRNGKey(0))
    assert int(sm.sum()) == 20
    # every kept point is one of the valid points
    dmin = np.min(np.linalg.norm(np.asarray(sub)[:, None] - ref[None], axis=-1), axis=1)
    assert dmin.max() < 1e-6
    empty, em = fuse_point_clouds(cs, depths, jnp.zeros_like(masks), 16)
    assert not bool(em.any()) and bool(jnp.all(jnp.isfinite(empty)))


def test_segments_backprojection(rng):
    cam, K, R, t = random_camera(rng, 48, 64)
    depth = np.full((48, 64), 1.5, np.float32)
    depth[10, 20] = np.nan
    seg_uv = np.array(
        [[[5, 5], [30, 40]], [[20, 10], [3, 3]], [[60, 40], [70, 40]], [[1, 1], [2, 2]]], np.float32
    )
    seg, ok = backproject_segments(
        cam, jnp.asarray(depth), jnp.asarray(seg_uv), jnp.array([True, True, True, False])
    )
    assert np.asarray(ok).tolist() == [True, False, False, False]
    ray = np.linalg.inv(K) @ np.array([30.0, 40.0, 1.0])
    np.testing.assert_allclose(np.asarray(seg)[0, 1], R @ (ray * 1.5) + t, atol=1e-5)
    assert np.all(np.asarray(seg)[1:] == 0)
    cs = stack_cameras([cam, cam])
    _segs, cats, m = fuse_segments(
        cs,
        jnp.stack([jnp.asarray(depth)] * 2),
        jnp.stack([jnp.asarray(seg_uv)] * 2),
        jnp.array([[0, 1, 2, 0], [2, 2, 1, 1]]),
        jnp.ones((2, 4), bool),
        6,
    )
    # per view: segment 0 and segment 3 (mask all True here) have depth at both ends
    assert int(m.sum()) == 4 and np.asarray(cats)[:4].tolist() == [0, 0, 2, 1]


def test_make_camera_rejects_bad_input():
    K = np.diag([390.0, 390.0, 1.0])
    with pytest.raises(ValueError, match="focal"):
        make_camera(np.diag([0.0, 390.0, 1.0]), np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="non-finite"):
        make_camera(K, np.full((3, 3), np.nan), np.zeros(3))
    with pytest.raises(ValueError, match="rotation"):
        make_camera(K, np.diag([1.0, 1.0, -1.0]), np.zeros(3))
    with pytest.raises(ValueError, match=r"shape|must be"):
        make_camera(K[:2], np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="near"):
        make_camera(K, np.eye(3), np.zeros(3), near=2.0, far=1.0)


def test_look_at_points_the_optical_axis():
    R = look_at([1.0, 0.0, 1.0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R[:, 2], -np.array([1.0, 0, 1]) / np.sqrt(2))
    cam = make_camera(
        np.diag([300.0, 300.0, 1.0]) + np.array([[0, 0, 32], [0, 0, 24], [0, 0, 0]]), R, [1.0, 0, 1]
    )
    uv, _z = project(cam, jnp.zeros((1, 3)))
    np.testing.assert_allclose(np.asarray(uv)[0], [32, 24], atol=1e-4)


def test_wrong_shapes_raise(rng):
    cam, *_ = random_camera(rng)
    with pytest.raises(ValueError, match="points"):
        project(cam, jnp.zeros((4, 2)))
    with pytest.raises(ValueError, match="mask"):
        backproject_depth(cam, jnp.ones((4, 5)), jnp.ones((5, 4), bool))
    with pytest.raises(ValueError, match="segments_uv"):
        backproject_segments(cam, jnp.ones((4, 5)), jnp.zeros((3, 2)))
    with pytest.raises(ValueError):
        compact(jnp.zeros((4, 3)), jnp.ones((5,), bool), 2)

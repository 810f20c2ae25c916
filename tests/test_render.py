"""Renderer checks: z-buffer against brute-force float64 ray casting, solids against
their signed distance functions, seam visibility, vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from s2g_jax.geometry import Platen
from s2g_jax.sim import dressed_positions, tshirt_mesh
from s2g_jax.sim.cameras import (
    SensorModel,
    ideal_sensor,
    make_rig,
    noisy_depth,
    perturb_cameras,
    rotation_from_vector,
)
from s2g_jax.sim.render import (
    cell_solids,
    garment_geometry,
    pixel_rays,
    rasterize_depth,
    render_views,
    solids_depth,
)


@pytest.fixture(scope="module")
def coarse():
    mesh = tshirt_mesh("M", spacing=0.06)
    x = dressed_positions(mesh, Platen(), jnp.array([0.01, -0.02, 0.05]))
    return mesh, np.asarray(x)


def _view(rig, k):
    return jax.tree_util.tree_map(lambda a: a[k], rig.cams)


def _ray_cast_mesh(o, rays, tri):
    """Moller-Trumbore in float64: nearest hit parameter per ray (inf for none)."""
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    out = np.full(len(rays), np.inf)
    for start in range(0, len(rays), 512):
        r = rays[start : start + 512, None]  # (R, 1, 3)
        p = np.cross(r, e2[None])
        det = np.sum(e1[None] * p, -1)
        inv = 1.0 / np.where(np.abs(det) < 1e-14, 1e-14, det)
        s = o - tri[None, :, 0]
        u = np.sum(s * p, -1) * inv
        q = np.cross(s, e1[None])
        v = np.sum(r * q, -1) * inv
        t = np.sum(e2[None] * q, -1) * inv
        hit = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (np.abs(det) > 1e-14)
        out[start : start + 512] = np.where(hit, t, np.inf).min(1)
    return out


def test_rasterized_depth_matches_float64_ray_casting(coarse):
    mesh, x = coarse
    rig = make_rig(scale=0.2)
    tri = x[mesh.faces].astype(np.float64)
    for k in range(rig.num_views):
        cam = _view(rig, k)
        depth, overflow = rasterize_depth(
            cam,
            rig.width,
            rig.height,
            jnp.asarray(x),
            jnp.asarray(mesh.faces),
            jnp.ones(len(mesh.faces), bool),
            tile=16,
        )
        assert int(overflow) == 0
        rays = np.asarray(pixel_rays(cam, rig.width, rig.height), np.float64)
        ref = _ray_cast_mesh(np.asarray(cam.t, np.float64), rays, tri).reshape(depth.shape)
        d = np.asarray(depth)
        both = np.isfinite(ref) & np.isfinite(d)
        assert both.sum() > 200, "the garment should fill part of every view"
        # coverage agrees except on a thin set of pixels exactly on triangle edges
        assert np.mean(np.isfinite(ref) != np.isfinite(d)) < 0.002
        err = np.abs(d[both] - ref[both])
        assert err.mean() < 1e-3 and np.percentile(err, 99) < 2e-3


def _sdf_box(p, c, h):
    q = np.abs(p - c) - h
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)


def _sdf_capsule(p, a, b, r):
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(ab @ ab, 1e-12), 0, 1)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=-1) - r


def test_solids_depth_lands_on_their_surfaces_and_nothing_is_in_front():
    rig = make_rig(scale=0.1)
    q = np.array([0.3, -0.5, 2.4, 0.2, -0.4, 0.0, -0.3, -0.5, 2.4, -0.2, -0.4, 0.0])
    solids = cell_solids(q=jnp.asarray(q, jnp.float32))
    s = jax.tree_util.tree_map(np.asarray, solids)

    def sdf(p):
        d = [_sdf_box(p, c, h) for c, h in zip(s.box_center, s.box_half, strict=True)]
        d += [
            _sdf_capsule(p, a, b, r) for a, b, r in zip(s.cap_a, s.cap_b, s.cap_radius, strict=True)
        ]
        return np.min(d, 0)

    for k in range(rig.num_views):
        cam = _view(rig, k)
        depth = np.asarray(solids_depth(cam, rig.width, rig.height, solids)).ravel()
        rays = np.asarray(pixel_rays(cam, rig.width, rig.height), np.float64)
        o = np.asarray(cam.t, np.float64)
        hit = np.isfinite(depth)
        assert hit.mean() > 0.2
        p = o + depth[hit, None] * rays[hit]
        assert np.abs(sdf(p)).max() < 2e-3
        # nothing is crossed before the hit (or anywhere, for a miss)
        for f in np.linspace(0.02, 0.995, 40):
            t = np.where(hit, depth * f, 3.0 * f)
            assert sdf(o + t[:, None] * rays).min() > -1e-4


def test_cell_views_have_no_clipped_triangles_and_see_the_garment():
    mesh = tshirt_mesh("M")
    x = dressed_positions(mesh, Platen(), jnp.zeros(3))
    views = render_views(make_rig(), x, garment_geometry(mesh), cell_solids())
    assert np.all(np.asarray(views.overflow) == 0)
    assert np.all(np.asarray(views.mask).sum((1, 2)) > 5000)
    assert np.all(np.asarray(views.depth)[np.asarray(views.mask)] > 0)
    # a sphere floated between the top camera and the neck hides the seams behind it
    geo = garment_geometry(mesh)
    sp = np.asarray(geo.seam_points(x), np.float64)
    centre, radius = np.array([0.2, 0.0, 0.4]), 0.08
    sol = cell_solids().with_capsules(
        jnp.asarray([centre], jnp.float32),
        jnp.asarray([centre], jnp.float32),
        jnp.array([radius]),
        jnp.array([True]),
    )
    hidden_views = render_views(make_rig(), x, geo, sol)
    eye = np.asarray(make_rig().cams.t[3], np.float64)
    d = (sp - eye) / np.linalg.norm(sp - eye, axis=1, keepdims=True)
    closest = eye + np.sum((centre - eye) * d, 1, keepdims=True) * d
    behind = np.linalg.norm(closest - centre, axis=1) < radius - 0.003
    assert behind.sum() > 20
    assert not np.any(np.asarray(hidden_views.seam_visible)[3] & behind)
    assert np.asarray(views.seam_visible)[3][behind].sum() > 10  # seen without it
    seams = np.asarray(views.seams)
    assert seams.max() <= 3 and (seams > 0).sum() > 500


def test_render_vmap_matches_single_worlds(coarse):
    mesh, x = coarse
    rig = make_rig(scale=0.2)
    geo, sol = garment_geometry(mesh), cell_solids()
    xs = jnp.stack([jnp.asarray(x), jnp.asarray(x) + jnp.array([0.02, 0.0, 0.01])])
    batched = jax.jit(jax.vmap(lambda xx: render_views(rig, xx, geo, sol, tile=16)))(xs)
    for i in range(2):
        one = render_views(rig, xs[i], geo, sol, tile=16)
        np.testing.assert_allclose(batched.depth[i], one.depth, atol=1e-6)
        np.testing.assert_array_equal(batched.seams[i], one.seams)


def test_geometry_padding_is_inert(coarse):
    mesh, x = coarse
    rig = make_rig(scale=0.2)
    geo = garment_geometry(mesh)
    padded = garment_geometry(
        mesh,
        num_faces=geo.faces.shape[0] + 50,
        num_samples=geo.seam_a.shape[0] + 30,
        num_pieces=geo.piece_first.shape[0] + 5,
    )
    a = render_views(rig, jnp.asarray(x), geo, cell_solids(), tile=16)
    b = render_views(rig, jnp.asarray(x), padded, cell_solids(), tile=16)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.seams, b.seams)
    with pytest.raises(ValueError, match="padding too small"):
        garment_geometry(mesh, num_faces=10)


def test_depth_noise_grows_with_range_and_keeps_holes():
    sensor = SensorModel(noise_base=0.001, noise_quadratic=0.004, hole_rate=0.1)
    depth = jnp.concatenate(
        [jnp.full((1, 200, 200), 0.6), jnp.full((1, 200, 200), 2.0), jnp.zeros((1, 200, 200))]
    )
    noisy = np.asarray(noisy_depth(jax.random.PRNGKey(0), depth, sensor))
    for k, z in ((0, 0.6), (1, 2.0)):
        kept = noisy[k][noisy[k] > 0]
        assert abs(len(kept) / 40000 - 0.9) < 0.01
        assert abs(np.std(kept) - (0.001 + 0.004 * z**2)) < 0.05 * (0.001 + 0.004 * z**2)
    assert np.all(noisy[2] == 0)
    exact = noisy_depth(jax.random.PRNGKey(0), depth, ideal_sensor())
    np.testing.assert_array_equal(exact, depth)


def test_rotation_vector_matches_scipy_and_ideal_calibration_is_exact(rng):
    for _ in range(5):
        w = rng.normal(size=3) * 0.3
        np.testing.assert_allclose(
            rotation_from_vector(jnp.asarray(w, jnp.float32)),
            Rotation.from_rotvec(w).as_matrix(),
            atol=1e-6,
        )
    rig = make_rig()
    same = perturb_cameras(jax.random.PRNGKey(1), rig.cams, ideal_sensor())
    np.testing.assert_allclose(same.R, rig.cams.R, atol=1e-7)
    moved = perturb_cameras(
        jax.random.PRNGKey(1), rig.cams, SensorModel(pose_rot_std=0.01, pose_trans_std=0.01)
    )
    assert np.all(np.abs(np.asarray(moved.t - rig.cams.t)) < 0.06)
    assert np.all(np.abs(np.linalg.det(np.asarray(moved.R)) - 1) < 1e-5)


def test_make_rig_rejects_bad_input():
    with pytest.raises(ValueError, match="at least one camera"):
        make_rig(())
    with pytest.raises(ValueError, match="scale"):
        make_rig(scale=0.0)

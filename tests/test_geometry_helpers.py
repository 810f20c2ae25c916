"""The geometry helpers other functions build on, each against its own float64 NumPy
reference on random inputs: platen unfolding and wrapping, candidate edges, depth
sampling, pixel back-projection, and the masked reductions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from s2g_jax.geometry import (
    Platen,
    candidate_edges,
    candidate_sq_distance,
    edge_lengths,
    make_camera,
    masked_mean,
    pixels_to_world,
    project,
    safe_sqrt,
    sample_depth,
    unfold_to_platen,
    wrap_onto_platen,
)
from s2g_jax.nets import masked_max
from s2g_jax.servo import within_tolerance

seeds = st.integers(0, 2**31 - 1)


# ------------------------------------------------------------------ platen unfolding


def unfold_reference(p: np.ndarray, length: float, width: float, thickness: float, tol: float):
    """Float64, one point at a time: a point hanging past an edge (or lying under the
    board) is swung about that edge line into the top plane, keeping its distance to
    the line; anything else is projected straight down."""
    hx, hy = length / 2, width / 2
    # each edge line: a point on it, its outward normal in the plane
    edges = [((0, hy), (0, 1)), ((0, -hy), (0, -1)), ((hx, 0), (1, 0)), ((-hx, 0), (-1, 0))]
    out = np.empty((len(p), 2))
    for i, (x, y, z) in enumerate(p):
        beyond = [np.dot((x - a[0], y - a[1]), n) for a, n in edges]
        e = int(np.argmax(beyond))
        o = beyond[e]
        hanging = o > 0 and z < -tol
        under = o <= 0 and z < -0.5 * thickness
        if not (hanging or under):
            out[i] = x, y
            continue
        n = edges[e][1]
        radius = np.hypot(o, max(-z, 0.0))
        foot = np.array([x, y]) - o * np.asarray(n, float)  # on the edge line
        out[i] = foot + radius * np.asarray(n, float)
    return out


@given(seeds)
def test_unfold_matches_a_per_point_reference(seed):
    rng = np.random.default_rng(seed)
    board = Platen(length=rng.uniform(0.4, 0.7), width=rng.uniform(0.2, 0.4))
    n = 64
    p = np.stack(
        [rng.uniform(-0.6, 0.6, n), rng.uniform(-0.4, 0.4, n), rng.uniform(-0.3, 0.05, n)], 1
    )
    p[:8, 2] = rng.uniform(-5e-4, 0.0, 8)  # estimation noise just under the top: projected
    got = np.asarray(unfold_to_platen(jnp.asarray(p, jnp.float32), board), np.float64)
    ref = unfold_reference(p, board.length, board.width, board.thickness, 1e-3)
    np.testing.assert_allclose(got, ref, atol=2e-6)


@given(seeds)
def test_wrap_then_unfold_gives_back_the_flat_layout(seed):
    """`wrap_onto_platen` is the inverse of `unfold_to_platen` for front-layer points
    over the board or past one edge only (more than the 1 mm `unfold_to_platen` counts as
    lying on the top); a point past a corner hangs at the corner."""
    rng = np.random.default_rng(seed)
    board = Platen()
    hx, hy = board.length / 2, board.width / 2
    n = 96
    flat = np.stack([rng.uniform(-0.55, 0.55, n), rng.uniform(-0.35, 0.35, n)], 1)
    over_x, over_y = np.abs(flat[:, 0]) - hx, np.abs(flat[:, 1]) - hy
    inside = (over_x <= 0) & (over_y <= 0)
    one_edge = ((over_x > 2e-3) & (over_y <= 0)) | ((over_y > 2e-3) & (over_x <= 0))
    keep = inside | one_edge
    assert keep.sum() >= n // 4
    # the others (past a corner, or within 2 mm past an edge) move inside: one shape
    flat = np.where(keep[:, None], flat, flat * [[hx / 0.55, hy / 0.35]])
    world = jax.jit(wrap_onto_platen)(
        jnp.asarray(flat, jnp.float32), jnp.zeros(n, bool), board, layer_gap=1e-6
    )
    w = np.asarray(world, np.float64)
    assert np.all(w[:, 2] <= 0) and np.all(np.abs(w[:, 0]) <= hx + 1e-5)
    assert np.all(np.abs(w[:, 1]) <= hy + 1e-5)
    back = np.asarray(jax.jit(unfold_to_platen)(world, board), np.float64)
    np.testing.assert_allclose(back, flat, atol=1e-5)


def test_wrap_puts_the_back_layer_under_the_board():
    board = Platen()
    flat = jnp.array([[0.0, 0.0], [0.1, -0.05], [0.0, 0.2]])
    w = np.asarray(wrap_onto_platen(flat, jnp.array([True, True, True]), board))
    np.testing.assert_allclose(w[:2, 2], -board.thickness, atol=1e-7)
    np.testing.assert_allclose(w[2], [0.0, board.width / 2, -0.06], atol=1e-6)


# ------------------------------------------------------------------ candidate edges


def chain_skeleton(rng, v=12):
    x = np.cumsum(rng.normal(0, 0.05, (v, 3)), axis=0)
    edges = np.array([[i, i + 1] for i in range(v - 1)] + [[0, v // 2], [3, v - 1]])
    return x, edges


def sq_distances_reference(p, x, edges):
    """(N, E) float64 squared point-to-segment distances, clamped projection."""
    a, b = x[edges[:, 0]], x[edges[:, 1]]
    ab = b - a
    s = np.einsum("nej,ej->ne", p[:, None] - a[None], ab) / np.maximum(np.sum(ab * ab, -1), 1e-300)
    s = np.clip(s, 0, 1)
    c = a[None] + s[..., None] * ab[None]
    return np.sum((p[:, None] - c) ** 2, -1)


_candidates = jax.jit(candidate_edges, static_argnums=3)
_candidate_distance = jax.jit(candidate_sq_distance)


@given(seeds, st.sampled_from([1, 3, 8, 16]))
def test_candidate_edges_are_the_k_nearest(seed, k):
    rng = np.random.default_rng(seed)
    x, edges = chain_skeleton(rng)
    p = rng.normal(0, 0.15, (30, 3)) + x.mean(0)
    cand = np.asarray(_candidates(jnp.asarray(p), jnp.asarray(x), jnp.asarray(edges), k))
    ref = sq_distances_reference(p, x, edges)
    kk = min(k, len(edges))
    assert cand.shape == (30, kk) and cand.min() >= 0 and cand.max() < len(edges)
    assert all(len(set(row)) == kk for row in cand.tolist())  # no edge twice
    # the chosen edges' distances are the kk smallest ones (ties may swap equal edges)
    chosen = np.sort(np.take_along_axis(ref, cand, 1), 1)
    np.testing.assert_allclose(chosen, np.sort(ref, 1)[:, :kk], rtol=1e-4, atol=1e-8)
    # the nearest of the candidates is the nearest edge of all
    d2 = np.asarray(
        _candidate_distance(jnp.asarray(p), jnp.asarray(x), jnp.asarray(edges), jnp.asarray(cand))
    )
    np.testing.assert_allclose(d2, ref.min(1), rtol=1e-4, atol=1e-8)


def test_candidate_distance_to_a_subset_and_its_gradient(rng):
    x, edges = chain_skeleton(rng)
    p = rng.normal(0, 0.15, (20, 3)) + x.mean(0)
    cand = rng.integers(0, len(edges), (20, 3))
    ref = sq_distances_reference(p, x, edges)
    want = np.take_along_axis(ref, cand, 1).min(1)
    args = jnp.asarray(p), jnp.asarray(x), jnp.asarray(edges), jnp.asarray(cand)
    np.testing.assert_allclose(np.asarray(candidate_sq_distance(*args)), want, rtol=1e-4, atol=1e-8)
    # the gradient in x against central differences of the float64 reference
    g = jax.jit(jax.grad(lambda xx: jnp.sum(candidate_sq_distance(args[0], xx, args[2], args[3]))))(
        args[1]
    )

    def energy_ref(xx):
        return np.take_along_axis(sq_distances_reference(p, xx, edges), cand, 1).min(1).sum()

    h, fd = 1e-6, np.zeros_like(x)
    for idx in np.ndindex(*x.shape):
        step = np.zeros_like(x)
        step[idx] = h
        fd[idx] = (energy_ref(x + step) - energy_ref(x - step)) / (2 * h)
    assert np.abs(fd).max() > 0.1  # the check has something to see
    np.testing.assert_allclose(np.asarray(g), fd, atol=1e-5)
    with pytest.raises(ValueError, match="candidates"):
        candidate_sq_distance(args[0], args[1], args[2], args[3][:5])


@given(seeds)
def test_edge_lengths_vs_numpy(seed):
    rng = np.random.default_rng(seed)
    x, edges = chain_skeleton(rng)
    x[edges[0, 1]] = x[edges[0, 0]]  # one zero-length edge
    got = np.asarray(edge_lengths(jnp.asarray(x), jnp.asarray(edges)))
    ref = np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=-1)
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-7)


# ------------------------------------------------------------------ camera helpers


def random_camera(rng, near=0.1, far=6.0):
    f = rng.uniform(200, 600)
    K = np.array([[f, 0, rng.uniform(20, 40)], [0, f * rng.uniform(0.9, 1.1), 24], [0, 0, 1]])
    R = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    t = rng.uniform(-1, 1, 3)
    return make_camera(K, R, t, near, far), K, R, t


@given(seeds)
def test_pixels_to_world_vs_float64_and_back(seed):
    rng = np.random.default_rng(seed)
    cam, K, R, t = random_camera(rng)
    uv = rng.uniform(-10, 70, (25, 2))
    z = rng.uniform(0.3, 4.0, 25)
    got = np.asarray(
        pixels_to_world(cam, jnp.asarray(uv, jnp.float32), jnp.asarray(z, jnp.float32))
    )
    rays = np.linalg.solve(K, np.concatenate([uv, np.ones((25, 1))], 1).T).T
    ref = (rays * z[:, None]) @ R.T + t
    np.testing.assert_allclose(got, ref, atol=5e-5)
    uv_back, z_back = project(cam, jnp.asarray(got))
    np.testing.assert_allclose(np.asarray(uv_back), uv, atol=5e-2)
    np.testing.assert_allclose(np.asarray(z_back), z, rtol=1e-5, atol=1e-5)


@given(seeds)
def test_sample_depth_vs_nearest_pixel_reference(seed):
    rng = np.random.default_rng(seed)
    cam, *_ = random_camera(rng, near=0.2, far=3.0)
    h, w = 12, 17
    depth = rng.uniform(0.1, 3.5, (h, w))  # some below near, some past far
    holes = rng.random((h, w)) < 0.2
    depth[holes] = rng.choice([0.0, -1.0, np.nan, np.inf], holes.sum())
    uv = rng.uniform(-3, w + 3, (60, 2))
    uv[:, 1] = rng.uniform(-3, h + 3, 60)
    uv[:4] = [[np.nan, 2.0], [3.0, np.inf], [-0.4, 0.4], [w - 0.6, h - 0.6]]
    d, ok = sample_depth(cam, jnp.asarray(depth, jnp.float32), jnp.asarray(uv, jnp.float32))
    d, ok = np.asarray(d), np.asarray(ok)
    for i, (u, v) in enumerate(uv):
        iu, iv = (np.rint(u), np.rint(v)) if np.isfinite(u) and np.isfinite(v) else (-1, -1)
        inside = 0 <= iu < w and 0 <= iv < h
        val = depth[int(iv), int(iu)] if inside else np.nan
        good = inside and np.isfinite(val) and 0.2 <= val <= 3.0
        assert ok[i] == good, (i, u, v, val)
        assert d[i] == (np.float32(val) if good else 0.0)
    assert np.all(np.isfinite(d))


# ------------------------------------------------------------------ masked reductions


@given(seeds)
def test_masked_mean_and_max_vs_numpy(seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 1, (20, 5))
    m = rng.random(20) < 0.4
    m[rng.integers(20)] = True
    got_mean = float(masked_mean(jnp.asarray(x[:, 0]), jnp.asarray(m)))
    np.testing.assert_allclose(got_mean, x[m, 0].mean(), rtol=1e-5, atol=1e-6)
    got_max = np.asarray(masked_max(jnp.asarray(x), jnp.asarray(m)))
    np.testing.assert_allclose(got_max, x[m].max(0), rtol=1e-6)
    none = jnp.zeros(20, bool)
    assert float(masked_mean(jnp.asarray(x[:, 0]), none)) == 0.0
    assert np.all(np.asarray(masked_max(jnp.asarray(x), none)) == 0.0)
    g = jax.grad(lambda a: jnp.sum(masked_max(a, none)) + masked_mean(a[:, 0], none))(
        jnp.asarray(x)
    )
    assert np.all(np.asarray(g) == 0.0)


def test_safe_sqrt_value_and_gradient_at_zero():
    v = jnp.array([0.0, 1e-12, 0.25, 4.0, -1e-9])
    np.testing.assert_allclose(np.asarray(safe_sqrt(v)), [0, 1e-6, 0.5, 2.0, 0.0], rtol=1e-6)
    g = np.asarray(jax.vmap(jax.grad(safe_sqrt))(v))
    assert np.all(np.isfinite(g)) and g[0] == 0.0 and g[-1] == 0.0
    np.testing.assert_allclose(g[2:4], [1.0, 0.25], rtol=1e-6)


def test_within_tolerance_per_region():
    errors = jnp.array([[0.001, -0.002, 0.01], [0.004, 0.0, 0.0], [0.0, 0.0, -0.03]])
    tol = jnp.array([0.003, 0.003, 0.02])
    assert np.asarray(within_tolerance(errors, tol)).tolist() == [True, False, False]
    assert np.asarray(within_tolerance(errors, tol * 10)).tolist() == [True, True, True]
    assert not bool(within_tolerance(jnp.array([[jnp.nan, 0.0, 0.0]]), tol)[0])

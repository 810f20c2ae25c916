import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from s2g_jax.geometry import (
    edge_sq_distances,
    mean_seam_distance,
    mean_vertex_to_edge_distance,
    nearest_edge_sq_distance,
    point_segment_sq_distance,
)


def brute_force(p, a, b, n=20001):
    """Float64 minimum over a dense sampling of the segment, refined by the exact formula."""
    s = np.linspace(0, 1, n)
    pts = a[:, None] + s[None, :, None] * (b - a)[:, None]
    return np.min(np.sum((pts - p[:, None]) ** 2, -1), axis=1)


@given(st.integers(0, 2**31 - 1))
def test_point_segment_distance_vs_brute_force(seed):
    rng = np.random.default_rng(seed)
    p, a, b = (rng.normal(0, 0.3, (40, 3)) for _ in range(3))
    b[:8] = a[:8]  # zero-length segments
    b[8:12] = a[8:12] + 1e-9
    d2 = np.asarray(point_segment_sq_distance(jnp.asarray(p), jnp.asarray(a), jnp.asarray(b)))
    ref = brute_force(p, a, b)
    np.testing.assert_allclose(d2, ref, rtol=1e-4, atol=1e-7)


def test_nearest_edge_vs_numpy_and_masking(rng):
    x = rng.normal(0, 0.2, (10, 3))
    edges = np.array([[i, i + 1] for i in range(9)] + [[0, 0 + 5]])
    p = rng.normal(0, 0.3, (30, 3))
    d_all = np.asarray(edge_sq_distances(jnp.asarray(p), jnp.asarray(x), jnp.asarray(edges)))
    ref = np.stack(
        [
            brute_force(p, np.repeat(x[i][None], 30, 0), np.repeat(x[j][None], 30, 0))
            for i, j in edges
        ],
        1,
    )
    np.testing.assert_allclose(d_all, ref, rtol=1e-4, atol=1e-7)
    mask = np.arange(30) % 3 != 0
    d2, idx = nearest_edge_sq_distance(
        jnp.asarray(p), jnp.asarray(x), jnp.asarray(edges), jnp.asarray(mask)
    )
    np.testing.assert_allclose(np.asarray(d2)[mask], ref.min(1)[mask], rtol=1e-4, atol=1e-7)
    assert np.all(np.asarray(d2)[~mask] == 0)
    # the returned edge attains the minimum (ties at shared vertices may pick either)
    at_idx = ref[np.arange(30), np.asarray(idx)]
    np.testing.assert_allclose(at_idx[mask], ref.min(1)[mask], rtol=1e-4, atol=1e-7)


def test_gradients_finite_for_degenerate_segments():
    g = jax.grad(lambda a, b, p: point_segment_sq_distance(p, a, b), argnums=(0, 1, 2))
    for a, b, p in [
        (jnp.zeros(3), jnp.zeros(3), jnp.ones(3)),  # zero length
        (jnp.zeros(3), jnp.ones(3), jnp.full(3, 0.5)),  # point on the segment
        (jnp.zeros(3), jnp.zeros(3), jnp.zeros(3)),
    ]:  # everything coincident
        for gi in g(a, b, p):
            assert bool(jnp.all(jnp.isfinite(gi)))


def test_mv2e_is_zero_on_itself_and_positive_when_shifted(rng):
    x = jnp.asarray(rng.normal(0, 0.2, (6, 3)))
    e = jnp.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]])
    assert float(mean_vertex_to_edge_distance(x, x, e)) == 0.0
    shifted = x + jnp.array([0.0, 0.0, 0.01])
    v = float(mean_vertex_to_edge_distance(shifted, x, e))
    assert 0 < v <= 0.01 + 1e-7


@given(st.integers(0, 2**31 - 1))
def test_mean_seam_distance_vs_brute_force(seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 0.2, (8, 3))
    edges = np.array([[i, i + 1] for i in range(7)])
    segs = rng.normal(0, 0.3, (6, 2, 3))
    mask = rng.random(6) < 0.6
    segs[~mask] = 1e6  # padding far away must not count
    ends = segs[mask].reshape(-1, 3)
    ref = np.stack(
        [brute_force(ends, np.repeat(x[i][None], len(ends), 0), np.repeat(x[j][None], len(ends), 0))
         for i, j in edges], 1
    )  # fmt: skip
    expect = np.mean(np.sqrt(ref.min(1))) if mask.any() else 0.0
    got = float(mean_seam_distance(jnp.asarray(segs), jnp.asarray(mask), jnp.asarray(x), edges))
    np.testing.assert_allclose(got, expect, rtol=1e-4, atol=1e-6)

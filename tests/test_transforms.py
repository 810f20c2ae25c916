"""jit(f) == f and vmap(f) == stacked f for the public geometry functions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from s2g_jax.geometry import (
    Platen,
    backproject_depth,
    candidate_edges,
    candidate_sq_distance,
    edge_lengths,
    kabsch_2d,
    kabsch_3d,
    make_camera,
    nearest_edge_sq_distance,
    pixels_to_world,
    project,
    sample_depth,
    unfold_to_platen,
    wrap_onto_platen,
)

CAM = make_camera(np.array([[300.0, 0, 16], [0, 300, 12], [0, 0, 1]]), np.eye(3), [0.0, 0, -1])
EDGES = jnp.array([[0, 1], [1, 2], [2, 3]])

CASES = {
    "project": (lambda p: project(CAM, p), lambda k: (jax.random.normal(k, (9, 3)) * 0.1,)),
    "backproject_depth": (
        lambda d: backproject_depth(CAM, d),
        lambda k: (jax.random.uniform(k, (6, 8), minval=0.5, maxval=2.0),),
    ),
    "kabsch_2d": (
        kabsch_2d,
        lambda k: tuple(jax.random.normal(j, (7, 2)) for j in jax.random.split(k)),
    ),
    "kabsch_3d": (
        kabsch_3d,
        lambda k: tuple(jax.random.normal(j, (7, 3)) for j in jax.random.split(k)),
    ),
    "nearest_edge": (
        lambda p, x: nearest_edge_sq_distance(p, x, EDGES),
        lambda k: tuple(
            jax.random.normal(j, s)
            for j, s in zip(jax.random.split(k), [(10, 3), (4, 3)], strict=True)
        ),
    ),
    "unfold": (
        lambda p: unfold_to_platen(p, Platen()),
        lambda k: (jax.random.normal(k, (12, 3)) * jnp.array([0.3, 0.2, 0.1]),),
    ),
    "wrap": (
        lambda f, back: wrap_onto_platen(f, back, Platen()),
        lambda k: (jax.random.normal(k, (12, 2)) * 0.3, jax.random.bernoulli(k, 0.5, (12,))),
    ),
    "candidate_edges": (
        lambda p, x: candidate_edges(p, x, EDGES, 2),
        lambda k: tuple(
            jax.random.normal(j, s)
            for j, s in zip(jax.random.split(k), [(10, 3), (4, 3)], strict=True)
        ),
    ),
    "candidate_sq_distance": (
        lambda p, x, c: candidate_sq_distance(p, x, EDGES, c),
        lambda k: (
            jax.random.normal(k, (10, 3)),
            jax.random.normal(jax.random.fold_in(k, 1), (4, 3)),
            jax.random.randint(jax.random.fold_in(k, 2), (10, 2), 0, 3),
        ),
    ),
    "edge_lengths": (lambda x: edge_lengths(x, EDGES), lambda k: (jax.random.normal(k, (4, 3)),)),
    "pixels_to_world": (
        lambda uv, d: pixels_to_world(CAM, uv, d),
        lambda k: (jax.random.uniform(k, (9, 2)) * 30, jax.random.uniform(k, (9,)) + 0.5),
    ),
    "sample_depth": (
        lambda d, uv: sample_depth(CAM, d, uv),
        lambda k: (jax.random.uniform(k, (6, 8)) * 3, jax.random.uniform(k, (9, 2)) * 9 - 1),
    ),
}


@pytest.mark.parametrize("name", list(CASES))
def test_jit_and_vmap_agree_with_plain_call(name):
    f, make = CASES[name]
    args = make(jax.random.PRNGKey(0))
    plain = f(*args)
    jitted = jax.jit(f)(*args)
    for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(jitted), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    batch = [make(k) for k in jax.random.split(jax.random.PRNGKey(1), 3)]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *batch)
    out = jax.vmap(f)(*stacked)
    for i, b in enumerate(batch):
        single = f(*b)
        for a, c in zip(jax.tree.leaves(out), jax.tree.leaves(single), strict=True):
            np.testing.assert_allclose(np.asarray(a[i]), np.asarray(c), rtol=1e-5, atol=1e-6)

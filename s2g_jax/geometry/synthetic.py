"""Observations sampled straight from a known skeleton, for tests, benchmarks and the
geometry demo (the simulator's rendered observations replace them for training)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from s2g_jax._checks import check_shape


# compiled as one program each: called eagerly, they would compile some 40 small ones
@functools.partial(jax.jit, static_argnames=("num_points", "num_segments"))
def sample_skeleton_observation(
    key: jax.Array,
    x: jax.Array,
    edges: jax.Array,
    edge_category: jax.Array,
    num_points: int,
    num_segments: int,
    surface_spread: jax.Array | float = 0.03,
    noise: jax.Array | float = 0.0,
    segment_length: jax.Array | float = 0.5,
) -> dict[str, jax.Array]:
    """Sample surface points around a skeleton's edges and seam segments along them.

    Points: a random edge, a random position on it, then an offset of up to
    ``surface_spread`` (m) perpendicular to the edge (in a random direction), plus
    isotropic Gaussian ``noise`` (m). Segments: a random edge and a random piece of
    it of relative length ``segment_length``, endpoints with the same noise, labelled
    with that edge's category.

    Args:
        key: PRNG key. x: (V, 3) float vertices; edges: (E, 2) int;
        edge_category: (E,) int. num_points, num_segments: static sizes.

    Returns:
        dict with points (Np, 3), point_mask (Np,), segments (Ns, 2, 3),
        segment_category (Ns,), segment_mask (Ns,) (masks all True).
    """
    check_shape("x", x, (None, 3))
    n_e = check_shape("edges", edges, ("E", 2))["E"]
    check_shape("edge_category", edge_category, (n_e,))
    kp, kt, kd, kn, ks, ku, kl, km = jax.random.split(key, 8)
    a, b = x[edges[:, 0]], x[edges[:, 1]]

    e_p = jax.random.randint(kp, (num_points,), 0, n_e)
    t = jax.random.uniform(kt, (num_points, 1))
    on_edge = a[e_p] + t * (b[e_p] - a[e_p])
    direction = b[e_p] - a[e_p]
    direction = direction / jnp.maximum(jnp.linalg.norm(direction, axis=-1, keepdims=True), 1e-9)
    r = jax.random.normal(kd, (num_points, 3))
    r = r - jnp.sum(r * direction, -1, keepdims=True) * direction
    r = r / jnp.maximum(jnp.linalg.norm(r, axis=-1, keepdims=True), 1e-9)
    radius = jnp.asarray(surface_spread) * jax.random.uniform(kl, (num_points, 1))
    points = on_edge + radius * r + jnp.asarray(noise) * jax.random.normal(kn, (num_points, 3))

    e_s = jax.random.randint(ks, (num_segments,), 0, n_e)
    rel = jnp.clip(jnp.asarray(segment_length), 0.0, 1.0)
    t0 = jax.random.uniform(ku, (num_segments, 1)) * (1 - rel)
    t01 = jnp.stack([t0, t0 + rel], axis=1)  # (Ns, 2, 1)
    seg = a[e_s][:, None] + t01 * (b[e_s] - a[e_s])[:, None]
    seg = seg + jnp.asarray(noise) * jax.random.normal(km, seg.shape)
    return {
        "points": points,
        "point_mask": jnp.ones((num_points,), bool),
        "segments": seg,
        "segment_category": edge_category[e_s],
        "segment_mask": jnp.ones((num_segments,), bool),
    }


@jax.jit
def perturb_skeleton(
    key: jax.Array, x: jax.Array, rigid: jax.Array | float = 0.01, local: jax.Array | float = 0.005
) -> jax.Array:
    """A plausible raw prediction: x moved by a small rigid in-plane motion (translation
    up to ``rigid`` m, rotation up to ``rigid`` rad about z) plus per-vertex Gaussian
    noise of std ``local`` m. x: (V, 3) -> (V, 3)."""
    kt, kr, kn = jax.random.split(key, 3)
    tr = jnp.asarray(rigid) * jax.random.uniform(kt, (3,), minval=-1.0, maxval=1.0)
    th = jnp.asarray(rigid) * jax.random.uniform(kr, (), minval=-1.0, maxval=1.0)
    c, s = jnp.cos(th), jnp.sin(th)
    rz = jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    centre = jnp.mean(x, 0)
    return (x - centre) @ rz.T + centre + tr + jnp.asarray(local) * jax.random.normal(kn, x.shape)


@functools.partial(jax.jit, static_argnames=("num_points", "num_segments"))
def refinement_problem(
    key: jax.Array,
    template: jax.Array,
    edges: jax.Array,
    edge_category: jax.Array,
    rigid: float = 0.005,
    local: float = 0.002,
    num_points: int = 2048,
    num_segments: int = 64,
) -> tuple[jax.Array, dict]:
    """A skeleton to refine and what it is refined against: an observation sampled
    round ``template`` (points within 1 cm of its edges, 1 mm noise) and the template
    perturbed (`perturb_skeleton` with ``rigid`` and ``local``, m) as the raw X~.

    Returns:
        (x_raw (V, 3), observation dict of `sample_skeleton_observation`).

    Example:
        >>> x_raw, obs = refinement_problem(key, sk.template, sk.edges, sk.edge_category)
    """
    k_obs, k_pert = jax.random.split(key)
    obs = sample_skeleton_observation(
        k_obs, template, edges, edge_category, num_points, num_segments,
        surface_spread=0.01, noise=0.001,
    )  # fmt: skip
    return perturb_skeleton(k_pert, template, rigid, local), obs

"""Point-to-segment distances and D_X(p), the distance from a point to the nearest
skeleton edge (used by Eq. 13 and by the MV2E metric).

Squared distances are the primary quantity: they are smooth everywhere, also for a
zero-length segment and for a point lying on a segment, so gradients stay finite.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from s2g_jax._checks import check_shape

_EPS = 1e-12


def point_segment_sq_distance(p: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    """Squared distance from points to segments, broadcasting over leading axes.

    Args:
        p, a, b: (..., D) float; the segment runs from a to b. a == b is allowed (the
            distance to the point a).

    Returns:
        (...) float squared distance.

    Example:
        >>> point_segment_sq_distance(jnp.array([0.0, 1.0]), jnp.zeros(2), jnp.array([2.0, 0]))
        Array(1., dtype=float32)
    """
    ab = b - a
    ap = p - a
    den = jnp.sum(ab * ab, axis=-1)
    s = jnp.clip(jnp.sum(ap * ab, axis=-1) / jnp.maximum(den, _EPS), 0.0, 1.0)
    d = ap - s[..., None] * ab
    return jnp.sum(d * d, axis=-1)


def safe_sqrt(x: jax.Array) -> jax.Array:
    """sqrt with a zero (not inf/NaN) gradient at 0."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def edge_sq_distances(points: jax.Array, x: jax.Array, edges: jax.Array) -> jax.Array:
    """(N, E) squared distance from each point to each skeleton edge.

    Args:
        points: (N, 3) float; x: (V, 3) float vertex coordinates; edges: (E, 2) int.
    """
    check_shape("points", points, (None, 3))
    check_shape("x", x, (None, 3))
    check_shape("edges", edges, (None, 2))
    a, b = x[edges[:, 0]], x[edges[:, 1]]
    return point_segment_sq_distance(points[:, None, :], a[None], b[None])


def nearest_edge_sq_distance(
    points: jax.Array, x: jax.Array, edges: jax.Array, mask: jax.Array | None = None
) -> tuple[jax.Array, jax.Array]:
    """D_X(p)^2 for each point: squared distance to the nearest skeleton edge.

    Args:
        points: (N, 3) float; x: (V, 3) float; edges: (E, 2) int;
        mask: (N,) bool, real points (None for all).

    Returns:
        d2: (N,) float, 0 for masked points; nearest: (N,) int32 index of that edge.
    """
    d2 = edge_sq_distances(points, x, edges)
    best = jnp.argmin(d2, axis=-1).astype(jnp.int32)
    dmin = jnp.min(d2, axis=-1)
    if mask is not None:
        check_shape("mask", mask, (points.shape[0],))
        dmin = jnp.where(mask, dmin, 0.0)
    return dmin, best


def candidate_edges(
    points: jax.Array, x: jax.Array, edges: jax.Array, num_candidates: int
) -> jax.Array:
    """(N, k) indices of the k edges nearest each point, for skeleton coordinates x.

    Used to fix, once, the few edges that can be a point's nearest while a skeleton
    moves a little (as Eq. 13 fixes Omega once); k is static.
    """
    d2 = edge_sq_distances(points, x, edges)
    k = min(num_candidates, edges.shape[0])
    return jax.lax.top_k(-d2, k)[1].astype(jnp.int32)


def candidate_sq_distance(
    points: jax.Array, x: jax.Array, edges: jax.Array, candidates: jax.Array
) -> jax.Array:
    """(N,) squared distance from each point to the nearest of its candidate edges.

    Args:
        points: (N, 3); x: (V, 3); edges: (E, 2); candidates: (N, k) int edge indices.
    """
    check_shape("candidates", candidates, (points.shape[0], None))
    a_e, b_e = x[edges[:, 0]], x[edges[:, 1]]  # (E, 3) edge end points
    # Which candidate is nearest needs no gradient (a minimum's gradient is its
    # argmin's); the distance is then taken to that one edge, so the backward pass
    # scatters N rows instead of N * k (about 2x faster refinement on the CPU).
    d_all = point_segment_sq_distance(points[:, None, :], a_e[candidates], b_e[candidates])
    pick = jnp.argmin(jax.lax.stop_gradient(d_all), -1)
    best = jnp.take_along_axis(candidates, pick[:, None], -1)[:, 0]
    return point_segment_sq_distance(points, a_e[best], b_e[best])


def edge_lengths(x: jax.Array, edges: jax.Array) -> jax.Array:
    """(E,) edge lengths of a skeleton with coordinates x: (V, 3) and edges: (E, 2)."""
    d = x[edges[:, 0]] - x[edges[:, 1]]
    return jnp.sqrt(jnp.sum(d * d, axis=-1))


def masked_mean(values: jax.Array, mask: jax.Array) -> jax.Array:
    """Mean of values over mask; 0 (not NaN) when the mask is empty."""
    m = mask.astype(values.dtype)
    return jnp.sum(values * m) / jnp.maximum(jnp.sum(m), 1.0)


def mean_vertex_to_edge_distance(
    x_pred: jax.Array, x_true: jax.Array, edges: jax.Array
) -> jax.Array:
    """MV2E: mean distance from predicted vertices to the true skeleton's edges.

    Args:
        x_pred, x_true: (V, 3) float; edges: (E, 2) int.
    """
    d2, _ = nearest_edge_sq_distance(x_pred, x_true, edges)
    return jnp.mean(safe_sqrt(d2))


def mean_seam_distance(
    segments: jax.Array, segment_mask: jax.Array, x: jax.Array, edges: jax.Array
) -> jax.Array:
    """() mean distance (m) of the valid seam endpoints to the skeleton x's edges; 0
    when there is no valid segment (a health check of an estimate against its seams).

    Args:
        segments: (Ns, 2, 3) float; segment_mask: (Ns,) bool; x: (V, 3); edges: (E, 2).

    Example:
        >>> mean_seam_distance(segs, smask, x, sk.edges)
    """
    n_s = check_shape("segments", segments, ("Ns", 2, 3))["Ns"]
    check_shape("segment_mask", segment_mask, (n_s,))
    w = jnp.repeat(segment_mask.astype(bool), 2)
    d2, _ = nearest_edge_sq_distance(segments.reshape(-1, 3), x, edges, w)
    return masked_mean(safe_sqrt(d2), w)

"""Topology-constrained skeleton refinement (Eq. 13).

Minimises, over vertex coordinates X,

    E(X) = lambda_seg * mean over seam endpoints of D_X(p)^2
         + lambda_pcd * mean over Omega of D_X(p)^2
         + lambda_len * mean over edges of | |X_i - X_j| - |X~_i - X~_j| |

starting from the network's raw prediction X~, where D_X(p) is the distance from p to
the nearest skeleton edge and Omega is the set of observed surface points within
delta of X~'s edges (chosen once, before optimising). Adam with cosine decay, a fixed
number of iterations in one `lax.scan`.

How D_X is evaluated inside the loop (static ``method``):

- ``"exact"``: every point against every edge at every iteration, O(N E).
- ``"candidates"`` (default): each point keeps the ``num_candidates`` edges nearest
  to it at X~, fixed once like Omega, O(N k). A point's distance to an edge changes
  by at most the largest vertex displacement, so the nearest edge stays among the
  candidates unless vertices move farther than the gap to the k-th edge;
  `experiments/bench_geometry.py` compares the result with the exact energy's.
"""

from __future__ import annotations

import functools
from typing import Literal

import jax
import jax.numpy as jnp
import optax
from flax import struct

from s2g_jax._checks import check_shape
from s2g_jax.geometry.distance import (
    candidate_edges,
    candidate_sq_distance,
    edge_lengths,
    nearest_edge_sq_distance,
)

Method = Literal["exact", "candidates"]
METHODS = ("exact", "candidates")


@struct.dataclass
class RefineParams:
    """Traced refinement settings (changing them does not recompile).

    Attributes:
        lambda_seg: () float, weight of the seam-endpoint term.
        lambda_pcd: () float, weight of the surface-point term.
        lambda_len: () float, weight of the edge-length term.
        learning_rate: () float, Adam's initial step (m), decayed by a cosine to 0.
            The paper's 0.01 is in its normalised units; in metres 0.01 overshoots
            (see the closing note of the foundation issue), 1e-3 converges.
        delta: () float, radius (m) around X~'s edges that selects Omega.
    """

    lambda_seg: jax.Array | float = 0.7
    lambda_pcd: jax.Array | float = 0.2
    lambda_len: jax.Array | float = 0.1
    learning_rate: jax.Array | float = 1e-3
    delta: jax.Array | float = 0.02


@struct.dataclass
class RefineResult:
    """Output of `refine_skeleton`.

    Attributes:
        x: (V, 3) float refined vertices (the input, unchanged, when not refined).
        refined: () bool, False when there was nothing to fit (no valid seam endpoint
            and no point in Omega) or the raw prediction was not finite.
        energy_initial: () float, E(X~) (0 when x_raw is not finite).
        energy_final: () float, E(X) at the returned X.
        num_endpoints: () int32, seam endpoints used.
        num_omega: () int32, surface points in Omega.
    """

    x: jax.Array
    refined: jax.Array
    energy_initial: jax.Array
    energy_final: jax.Array
    num_endpoints: jax.Array
    num_omega: jax.Array


def _check_inputs(x_raw, edges, points, point_mask, segments, segment_mask, method):
    check_shape("x_raw", x_raw, ("V", 3))
    check_shape("edges", edges, (None, 2))
    n_p = check_shape("points", points, ("Np", 3))["Np"]
    check_shape("point_mask", point_mask, (n_p,))
    n_s = check_shape("segments", segments, ("Ns", 2, 3))["Ns"]
    check_shape("segment_mask", segment_mask, (n_s,))
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")


def _clean(points, mask):
    m = mask.astype(bool) & jnp.all(jnp.isfinite(points), -1)
    return jnp.where(m[:, None], points, 0.0), m


def _point_term(points, weights, x_raw, edges, method, num_candidates):
    """A function x -> sum_p w_p D_x(p)^2 for the chosen evaluation method."""
    if method == "exact":
        return lambda x: jnp.sum(weights * nearest_edge_sq_distance(points, x, edges)[0])
    cand = candidate_edges(points, x_raw, edges, num_candidates)
    return lambda x: jnp.sum(weights * candidate_sq_distance(points, x, edges, cand))


def _energy_fn(x_raw, edges, points, point_mask, segments, segment_mask, params, method, k):
    endpoints, end_mask = _clean(segments.reshape(-1, 3), jnp.repeat(segment_mask, 2))
    points, pmask = _clean(points, point_mask)
    d2_raw, _ = nearest_edge_sq_distance(points, x_raw, edges, pmask)
    omega = pmask & (d2_raw < jnp.asarray(params.delta) ** 2)
    n_end = jnp.sum(end_mask)
    n_omega = jnp.sum(omega)
    w_end = end_mask / jnp.maximum(n_end, 1).astype(points.dtype)
    w_pts = omega / jnp.maximum(n_omega, 1).astype(points.dtype)
    seg_term = _point_term(endpoints, w_end, x_raw, edges, method, k)
    pcd_term = _point_term(points, w_pts, x_raw, edges, method, k)
    rest = edge_lengths(x_raw, edges)

    def energy(x):
        d = x[edges[:, 0]] - x[edges[:, 1]]
        e_len = jnp.mean(jnp.abs(jnp.sqrt(jnp.sum(d * d, -1) + 1e-12) - rest))
        return (
            params.lambda_seg * seg_term(x)
            + params.lambda_pcd * pcd_term(x)
            + params.lambda_len * e_len
        )

    return energy, n_end.astype(jnp.int32), n_omega.astype(jnp.int32)


def refinement_energy(
    x: jax.Array,
    x_raw: jax.Array,
    edges: jax.Array,
    points: jax.Array,
    point_mask: jax.Array,
    segments: jax.Array,
    segment_mask: jax.Array,
    params: RefineParams = RefineParams(),
    method: Method = "exact",
    num_candidates: int = 8,
) -> jax.Array:
    """E(X) of Eq. 13 for vertices x, with Omega and rest lengths taken from x_raw.

    Args:
        x: (V, 3) float vertices to evaluate; x_raw: (V, 3) float raw prediction X~.
        edges: (E, 2) int; points: (Np, 3) float, point_mask: (Np,) bool;
        segments: (Ns, 2, 3) float seam endpoints, segment_mask: (Ns,) bool.
        params: weights and delta; method, num_candidates: static, see the module
            docstring.

    Returns:
        () float energy (empty terms contribute 0).

    Example:
        >>> e = refinement_energy(x, x_raw, sk.edges, pts, pmask, segs, smask)
    """
    _check_inputs(x_raw, edges, points, point_mask, segments, segment_mask, method)
    check_shape("x", x, x_raw.shape)
    energy, _, _ = _energy_fn(
        x_raw, edges, points, point_mask, segments, segment_mask, params, method, num_candidates
    )
    return energy(x)


@functools.partial(jax.jit, static_argnames=("num_iters", "method", "num_candidates"))
def refine_skeleton(
    x_raw: jax.Array,
    edges: jax.Array,
    points: jax.Array,
    point_mask: jax.Array,
    segments: jax.Array,
    segment_mask: jax.Array,
    params: RefineParams = RefineParams(),
    num_iters: int = 50,
    method: Method = "candidates",
    num_candidates: int = 8,
) -> RefineResult:
    """Refine a raw skeleton prediction against the observation (Eq. 13).

    One example; `jax.vmap` it for a batch. Compiled once per shape and static
    setting; the `RefineParams` values are traced.

    Args:
        x_raw: (V, 3) float, the network's raw prediction X~ (m).
        edges: (E, 2) int, skeleton edges.
        points: (Np, 3) float observed surface points, point_mask: (Np,) bool.
        segments: (Ns, 2, 3) float seam segment endpoints, segment_mask: (Ns,) bool.
        params: traced weights, step size and delta.
        num_iters: static, Adam iterations.
        method: static, how D_X is evaluated (module docstring).
        num_candidates: static, edges per point for ``method="candidates"``.

    Returns:
        `RefineResult`. With no valid endpoint and no point in Omega, or a non-finite
        x_raw, x is x_raw unchanged and ``refined`` is False.

    Example:
        >>> res = refine_skeleton(x_raw, sk.edges, pts, pmask, segs, smask)
        >>> res.x.shape
        (46, 3)
    """
    _check_inputs(x_raw, edges, points, point_mask, segments, segment_mask, method)
    if num_iters < 1:
        raise ValueError(f"num_iters must be >= 1, got {num_iters}")
    if num_candidates < 1:
        raise ValueError(f"num_candidates must be >= 1, got {num_candidates}")
    raw_ok = jnp.all(jnp.isfinite(x_raw))
    x0 = jnp.where(raw_ok, x_raw, 0.0)
    energy, n_end, n_omega = _energy_fn(
        x0, edges, points, point_mask, segments, segment_mask, params, method, num_candidates
    )
    do_fit = raw_ok & ((n_end > 0) | (n_omega > 0))
    opt = optax.adam(optax.cosine_decay_schedule(params.learning_rate, num_iters))

    def step(carry, _):
        x, state = carry
        e, g = jax.value_and_grad(energy)(x)
        upd, state = opt.update(g, state, x)
        return (optax.apply_updates(x, upd), state), e

    (x_fit, _), trace = jax.lax.scan(step, (x0, opt.init(x0)), None, length=num_iters)
    e0 = jnp.where(raw_ok, trace[0], 0.0)
    return RefineResult(
        x=jnp.where(do_fit, x_fit, x_raw),
        refined=do_fit,
        energy_initial=e0,
        energy_final=jnp.where(do_fit, energy(x_fit), e0),
        num_endpoints=n_end,
        num_omega=n_omega,
    )

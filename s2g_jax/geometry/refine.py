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
  `experiments/bench_geometry.py` compares the result with the exact energy's. k=4
  (the default since 2026-12-22) and k=8 gave the same refined vertices to 0.0000
  mm on 32 rendered and 16 synthetic states (2 CPU cores), and k=4 is faster on both
  backends (the GPU kernel's iteration gathers half as many edges).
  This path is hand-written for speed: coordinates are kept as three (N,) arrays
  (XLA's CPU backend vectorises those, not trailing axes of size 3) and the gradient
  is written out (the closest point's envelope gradient, scattered to the two edge
  ends) instead of traced by autodiff; `tests/test_refine.py` checks it against
  `jax.grad` of `refinement_energy`. About 5x faster than autodiff on 2 CPU cores.
  One form serves CPUs and GPUs: a GPU-specific variant (one variadic reduction for
  the nearest candidate, a one-hot sum in place of the scatter) was measured on an
  H100 and was slower (1.27 vs 0.78 ms at batch 1, 22 vs 16 us per skeleton at 256).

The edge-length term has a kink at every edge's rest length, and X~ sits on all of
them; its slope there is taken as 0 (`LENGTH_DEADBAND`), so the first Adam step is
set by the observations and not by how two square roots rounded. A few states stay
sensitive at the sub-millimetre level: moving X~ by 0.1 um can still move single
refined vertices by up to ~0.9 mm (1 of 32 rendered states; the median by 0.0001
mm), because Adam rescales the tiny gradients along directions the energy barely
constrains (vertices sliding along their edges). Approximations are therefore
compared with the exact method against that floor, not against zero.
"""

from __future__ import annotations

import functools
from typing import Literal

import jax
import jax.numpy as jnp
import optax

from s2g_jax import _struct as struct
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
        delta: () float, radius (m) around X~'s edges that selects Omega. 0.01: on
            rendered observations of simulated shirts and the shipped model, the
            design's starting value of 0.02 let in surface points that pulled the
            skeleton off its seams (refined median vertex error 10.21 mm against
            9.91 mm at 0.01, 240 held-out states; 0.005-0.01 are equal).
    """

    lambda_seg: jax.Array | float = 0.7
    lambda_pcd: jax.Array | float = 0.2
    lambda_len: jax.Array | float = 0.1
    learning_rate: jax.Array | float = 1e-3
    delta: jax.Array | float = 0.01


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
        num_omega_used: () int32, of those, the ones the energy used: all of them,
            except with ``method="candidates"`` when Omega holds more than
            ``max_omega`` points (then the first ``max_omega``).
    """

    x: jax.Array
    refined: jax.Array
    energy_initial: jax.Array
    energy_final: jax.Array
    num_endpoints: jax.Array
    num_omega: jax.Array
    num_omega_used: jax.Array


#: (m) an edge whose length is within this of its rest length feels no length-term
#: gradient. The term |L - rest| has its kink at rest, and at X~ every edge sits there:
#: L and rest then differ by rounding alone, so the slope's sign (+-lambda_len / E
#: per edge, larger than the point terms' gradients at the start) was set by how a
#: compiler rounded two square roots. Adam's first step normalises it to a full step
#: of the learning rate, so the refined skeleton moved by millimetres with the batch
#: size (up to 5.9 mm between batch 16 and 32 on 2 CPU cores, 2026-12-22). With a
#: slope of 0 at the kink the first step follows the observations only.
LENGTH_DEADBAND = 1e-6


def length_slope(residual: jax.Array) -> jax.Array:
    """The slope of |r| used for the edge-length term: sign(r), 0 where |r| <=
    `LENGTH_DEADBAND`. residual: any shape, L - rest (m)."""
    negative = jnp.where(residual < -LENGTH_DEADBAND, -1.0, 0.0)
    return jnp.where(residual > LENGTH_DEADBAND, 1.0, negative)


@jax.custom_jvp
def _length_residual(r: jax.Array) -> jax.Array:
    """|r|, differentiated with `length_slope`."""
    return jnp.abs(r)


@_length_residual.defjvp
def _length_residual_jvp(primals, tangents):
    (r,), (dr,) = primals, tangents
    return jnp.abs(r), length_slope(r).astype(dr.dtype) * dr


def _check_inputs(x_raw, edges, points, point_mask, segments, segment_mask, method):
    check_shape("x_raw", x_raw, ("V", 3))
    check_shape("edges", edges, (None, 2))
    n_p = check_shape("points", points, ("Np", 3))["Np"]
    check_shape("point_mask", point_mask, (n_p,))
    n_s = check_shape("segments", segments, ("Ns", 2, 3))["Ns"]
    check_shape("segment_mask", segment_mask, (n_s,))
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")


def _check_static(num_iters: int, num_candidates: int, max_omega: int | None) -> None:
    if num_iters < 1:
        raise ValueError(f"num_iters must be >= 1, got {num_iters}")
    if num_candidates < 1:
        raise ValueError(f"num_candidates must be >= 1, got {num_candidates}")
    if max_omega is not None and max_omega < 1:
        raise ValueError(f"max_omega must be >= 1 or None, got {max_omega}")


def _result(raw_ok, x_raw, x_fit, e0, e_fit, n_end, n_omega, n_used) -> RefineResult:
    """The `RefineResult` (one skeleton, or a batch: scalars then have shape (B,)):
    x_raw back unchanged where it was not finite or there was nothing to fit."""
    do_fit = raw_ok & ((n_end > 0) | (n_omega > 0))
    e0 = jnp.where(raw_ok, e0, 0.0)
    return RefineResult(
        x=jnp.where(do_fit[..., None, None], x_fit, x_raw),
        refined=do_fit,
        energy_initial=e0,
        energy_final=jnp.where(do_fit, e_fit, e0),
        num_endpoints=n_end.astype(jnp.int32),
        num_omega=n_omega.astype(jnp.int32),
        num_omega_used=n_used.astype(jnp.int32),
    )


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
        e_len = jnp.mean(_length_residual(jnp.sqrt(jnp.sum(d * d, -1) + 1e-12) - rest))
        return (
            params.lambda_seg * seg_term(x)
            + params.lambda_pcd * pcd_term(x)
            + params.lambda_len * e_len
        )

    return energy, n_end.astype(jnp.int32), n_omega.astype(jnp.int32)


def _soa_segments(p, a, b):
    """Closest-point parameter t and offset p - q for points p against segments (a, b),
    each a 3-tuple of broadcastable coordinate arrays (structure of arrays)."""
    ab = [bi - ai for ai, bi in zip(a, b, strict=True)]
    ap = [pi - ai for pi, ai in zip(p, a, strict=True)]
    den = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]
    dot = ap[0] * ab[0] + ap[1] * ab[1] + ap[2] * ab[2]
    t = jnp.clip(dot / jnp.maximum(den, 1e-12), 0.0, 1.0)
    return t, [u - t * v for u, v in zip(ap, ab, strict=True)]


def _sq(v):
    return v[0] * v[0] + v[1] * v[1] + v[2] * v[2]


def _candidate_problem(x0, edges, points, point_mask, segments, segment_mask, params,
                       num_candidates, max_omega=None):  # fmt: skip
    """Eq. 13 with candidate edges in structure-of-arrays form (module docstring).

    Returns energy(xs) and grad(xs) on 3-tuples of (V,) coordinates, n_end, n_omega
    and the number of Omega points used (at most ``max_omega``). The two functions
    close over the points ``p`` (3 x (N,)), weights ``w`` (N,), candidate edge ends
    ``ia``/``ib`` (k, N), rest lengths and ``lam_len``."""
    n_v, n_e = x0.shape[0], edges.shape[0]
    endpoints, end_mask = _clean(segments.reshape(-1, 3), jnp.repeat(segment_mask, 2))
    pts, pmask = _clean(points, point_mask)
    n_ends = endpoints.shape[0]
    allp = jnp.concatenate([endpoints, pts])
    p = [allp[:, i] for i in range(3)]
    e0, e1 = edges[:, 0], edges[:, 1]
    xs0 = [x0[:, i] for i in range(3)]
    # one dense pass at X~: Omega and each point's candidate edges
    _, dv = _soa_segments([c[None] for c in p], [c[e0][:, None] for c in xs0],
                          [c[e1][:, None] for c in xs0])  # fmt: skip
    d2 = _sq(dv)  # (E, N)
    omega = pmask & (jnp.min(d2[:, n_ends:], 0) < jnp.asarray(params.delta) ** 2)
    n_end, n_omega = jnp.sum(end_mask), jnp.sum(omega)
    n_pts = pts.shape[0]
    if max_omega is not None and max_omega < n_pts:
        # only Omega's points enter the energy: keep the first max_omega of them
        keep = jnp.nonzero(omega, size=max_omega, fill_value=0)[0]
        used = jnp.arange(max_omega) < n_omega
        d2 = jnp.concatenate([d2[:, :n_ends], d2[:, n_ends + keep]], 1)
        p = [jnp.concatenate([c[:n_ends], c[n_ends + keep]]) for c in p]
    else:
        used = omega
    n_used = jnp.sum(used)
    w = jnp.concatenate([
        params.lambda_seg * end_mask / jnp.maximum(n_end, 1).astype(allp.dtype),
        params.lambda_pcd * used / jnp.maximum(n_used, 1).astype(allp.dtype),
    ])  # fmt: skip
    k = min(num_candidates, n_e)
    cand = jax.lax.top_k(-d2.T, k)[1].T  # (k, N)
    ia_k, ib_k = e0[cand], e1[cand]
    rest = edge_lengths(x0, edges)
    lam_len = params.lambda_len / n_e

    def nearest(xs):
        """Per point: the nearest candidate's end vertices, t and offset p - q."""
        t, dv = _soa_segments([c[None] for c in p], [c[ia_k] for c in xs],
                              [c[ib_k] for c in xs])  # fmt: skip
        d2 = _sq(dv)
        sel = jnp.arange(k)[:, None] == jnp.argmin(d2, 0)
        pick = lambda a: jnp.sum(jnp.where(sel, a, 0), 0)  # noqa: E731
        return pick(ia_k), pick(ib_k), pick(t), [pick(d) for d in dv], jnp.min(d2, 0)

    def lengths(xs):
        de = [c[e0] - c[e1] for c in xs]
        return de, jnp.sqrt(_sq(de) + 1e-12)

    def energy(xs):  # each point against the nearest of its candidates, plus lengths
        _, _, _, _, d2 = nearest(xs)
        _, length = lengths(xs)
        return jnp.sum(w * d2) + lam_len * jnp.sum(jnp.abs(length - rest))

    def grad(xs):
        ia, ib, t, dv, _ = nearest(xs)
        de, length = lengths(xs)
        # d|L - rest|/dL (`length_slope`: 0 at the kink), times dL/dx
        s = length_slope(length - rest) * lam_len / length
        # every contribution to a vertex in one scatter: to the closest point's two
        # edge ends, weighted (1 - t) and t, and the length term's to both ends
        idx = jnp.concatenate([ia, ib, e0, e1])
        vals = []
        for d, q in zip(dv, de, strict=True):
            gq = -2.0 * w * d  # dE/dq for each point's closest point q
            gl = s * q
            vals.append(jnp.concatenate([(1.0 - t) * gq, t * gq, gl, -gl]))
        # stacked coordinate-major, then transposed: stacking along a last axis of 3
        # made XLA's CPU backend fuse the whole gradient into one unvectorised loop
        # (4.5 against 2.3 ms at batch 1 on 2 CPU cores, 2026-12-22)
        g = jax.ops.segment_sum(jnp.stack(vals, 0).T, idx, n_v)  # (V, 3)
        return [g[:, 0], g[:, 1], g[:, 2]]

    return energy, grad, n_end, n_omega, n_used


def _candidate_refine(x0, edges, points, point_mask, segments, segment_mask, params,
                      num_iters, num_candidates, max_omega, unroll):  # fmt: skip
    """The ``"candidates"`` method: optax Adam on `_candidate_problem`'s gradient.

    Returns (x_fit (V, 3), energy at x0, energy at x_fit, n_end, n_omega, n_used)."""
    energy, grad, n_end, n_omega, n_used = _candidate_problem(
        x0, edges, points, point_mask, segments, segment_mask, params, num_candidates,
        max_omega,
    )  # fmt: skip
    xs0 = [x0[:, i] for i in range(3)]
    opt = optax.adam(optax.cosine_decay_schedule(params.learning_rate, num_iters))

    def step(carry, _):
        xs, state = carry
        upd, state = opt.update(grad(xs), state, xs)
        return (optax.apply_updates(xs, upd), state), None

    init = (xs0, opt.init(xs0))
    (xs, _), _ = jax.lax.scan(step, init, None, length=num_iters, unroll=unroll)
    return jnp.stack(xs, -1), energy(xs0), energy(xs), n_end, n_omega, n_used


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
    num_candidates: int = 4,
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


@functools.partial(
    jax.jit, static_argnames=("num_iters", "method", "num_candidates", "max_omega", "unroll")
)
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
    num_candidates: int = 4,
    max_omega: int | None = 256,
    unroll: int = 1,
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
        max_omega: static, with ``method="candidates"``, at most this many Omega
            points enter the energy (None: all). Omega is a thin band round the
            edges: 29-133 of 2048 rendered points on 128 simulated short-sleeve
            states and 38-99 on 32 long-sleeve ones (delta 0.01, 2026-12-22), so
            256 loses none in practice. Each slot costs time at every iteration:
            on 2 CPU cores 512 slots took 3.1 ms at batch 1 and 256 took 2.2 ms.
            ``num_omega_used`` reports a cut.
        unroll: static, iterations per `lax.scan` step (more: fewer loop trips and
            kernel launches on a GPU, longer compiles).

    Returns:
        `RefineResult`. With no valid endpoint and no point in Omega, or a non-finite
        x_raw, x is x_raw unchanged and ``refined`` is False.

    Example:
        >>> res = refine_skeleton(x_raw, sk.edges, pts, pmask, segs, smask)
        >>> res.x.shape
        (46, 3)
    """
    _check_inputs(x_raw, edges, points, point_mask, segments, segment_mask, method)
    _check_static(num_iters, num_candidates, max_omega)
    raw_ok = jnp.all(jnp.isfinite(x_raw))
    x0 = jnp.where(raw_ok, x_raw, 0.0)
    if method == "candidates":
        x_fit, e0, e_fit, n_end, n_omega, n_used = _candidate_refine(
            x0, edges, points, point_mask, segments, segment_mask, params, num_iters,
            num_candidates, max_omega, unroll,
        )  # fmt: skip
    else:
        energy, n_end, n_omega = _energy_fn(
            x0, edges, points, point_mask, segments, segment_mask, params, method,
            num_candidates,
        )  # fmt: skip
        opt = optax.adam(optax.cosine_decay_schedule(params.learning_rate, num_iters))

        def step(carry, _):
            x, state = carry
            e, g = jax.value_and_grad(energy)(x)
            upd, state = opt.update(g, state, x)
            return (optax.apply_updates(x, upd), state), e

        init = (x0, opt.init(x0))
        (x_fit, _), trace = jax.lax.scan(step, init, None, length=num_iters, unroll=unroll)
        e0, e_fit, n_used = trace[0], energy(x_fit), n_omega
    return _result(raw_ok, x_raw, x_fit, e0, e_fit, n_end, n_omega, n_used)

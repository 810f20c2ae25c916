"""The candidate-edge Eq. 13 refinement as one GPU kernel (Pallas, Triton backend).

On a GPU the XLA form of `refine._candidate_refine` runs each of its 50 Adam
iterations as a chain of small kernels (nearest candidate, scatter, update) and waits
on every launch: about 20 us per iteration at batch 1 on an H100 or H200, where the
arithmetic needs well under one. Here one program per skeleton runs every iteration:
it keeps the vertex coordinates in global memory (the gathers read them by index),
adds the gradient contributions into one vertex-by-point tile per coordinate by
one-hot selects and sums it once per iteration, skips the point chunks past the
last active point, and carries Adam's moments in registers. The setup (Omega, the
compaction, each point's candidate edges) is the XLA code of
`refine._candidate_problem`, so both forms minimise the same energy from the same
inputs; they differ only in the order of floating-point sums.

`refine_skeletons_fused` is meant for GPUs. ``interpret=True`` runs the same kernel
through Pallas's interpreter on any backend (slow; for tests).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import optax
from jax.experimental import pallas as pl

from s2g_jax import _pallas
from s2g_jax._checks import check_shape
from s2g_jax.geometry import refine as _refine
from s2g_jax.geometry.refine import RefineParams, RefineResult

_B1, _B2, _EPS = 0.9, 0.999, 1e-8  # optax.adam's defaults, as `refine` uses them
CHUNK = 128  # points per one-hot reduction (a (V, CHUNK) tile per coordinate)
#: batches up to this size run 8 warps per program by default, larger ones 4. At
#: batch 1 a skeleton is one program on one SM and 8 warps cut its time (H200,
#: 50 iterations: 0.864 against 1.368 ms; the XLA loop 1.113 ms); at batch 256 the
#: two were within 2-9 % in two runs, 4 ahead (docs/benchmarks.md).
SMALL_BATCH = 16


def _kernel(num_iters, k, n_p, n_v, n_e, chunk, interpret):
    """The kernel for one skeleton per program (sizes static, padded to powers of 2).

    Per iteration: for each chunk of ``chunk`` points, the nearest of its k candidate
    edges (gathered from the coordinates in ``x_ref``) and its gradient contributions,
    added into one (n_v, chunk) tile per coordinate by one-hot selects; the tiles are
    summed over their points once per iteration (deterministic, unlike atomics). Only
    the chunks that hold active points run (``cnt_ref``: endpoint slots plus the Omega
    points used). Then the edge-length term the same way, and Adam's update."""
    barrier = _pallas.barrier(interpret)

    def kernel(pts, w_ref, ia_ref, ib_ref, x0_ref, e_ref, rest_ref, ew_ref, sched_ref,
               cnt_ref, x_ref):  # fmt: skip
        b = pl.program_id(0)
        xo = b * 3 * n_v  # this skeleton's coordinates: x, y, z blocks of n_v
        po, co, eo = b * 3 * n_p, b * k * n_p, b * n_e
        n_chunks = (cnt_ref[b] + (chunk - 1)) // chunk
        e0, e1 = e_ref[pl.ds(0, n_e)], e_ref[pl.ds(n_e, n_e)]
        rest, ew = rest_ref[pl.ds(eo, n_e)], ew_ref[pl.ds(eo, n_e)]
        xs0 = [x0_ref[pl.ds(xo + c * n_v, n_v)] for c in range(3)]
        for c in range(3):
            x_ref[pl.ds(xo + c * n_v, n_v)] = xs0[c]
        zeros = jnp.zeros((n_v,), jnp.float32)
        tile0 = jnp.zeros((n_v, chunk), jnp.float32)
        vid = jnp.arange(n_v, dtype=jnp.int32)[:, None]

        def points_chunk(ci, acc):
            off = ci * chunk
            px = [pts[pl.ds(po + c * n_p + off, chunk)] for c in range(3)]
            w = w_ref[pl.ds(b * n_p + off, chunk)]
            best = None
            for j in range(k):  # the nearest of each point's k candidate edges
                ia = ia_ref[pl.ds(co + j * n_p + off, chunk)]
                ib = ib_ref[pl.ds(co + j * n_p + off, chunk)]
                a = [x_ref[xo + c * n_v + ia] for c in range(3)]
                bb = [x_ref[xo + c * n_v + ib] for c in range(3)]
                t, dv = _refine._soa_segments(px, a, bb)
                d2 = _refine._sq(dv)
                if best is None:
                    best = (d2, ia, ib, t, dv)
                else:
                    closer = d2 < best[0]  # strict: the first minimum, as argmin
                    best = (
                        jnp.where(closer, d2, best[0]),
                        jnp.where(closer, ia, best[1]),
                        jnp.where(closer, ib, best[2]),
                        jnp.where(closer, t, best[3]),
                        [jnp.where(closer, u, q) for u, q in zip(dv, best[4], strict=True)],
                    )
            _, ia, ib, t, dv = best
            # an edge's two ends differ, so each tile entry takes at most one of them
            at_a, at_b = vid == ia[None, :], vid == ib[None, :]
            out = []
            for c in range(3):
                gq = (-2.0 * w * dv[c])[None, :]  # dE/dq for each point's closest point q
                out.append(acc[c] + jnp.where(at_a, (1.0 - t[None, :]) * gq,
                                              jnp.where(at_b, t[None, :] * gq, 0.0)))  # fmt: skip
            return out

        def step(it, carry):
            xs, m, v = carry
            barrier()  # this iteration's coordinates visible to every thread
            acc = jax.lax.fori_loop(0, n_chunks, points_chunk, [tile0] * 3)
            # edge-length term: d|L - rest|/dL as jax.grad(jnp.abs) has it (+1 at 0)
            de = [x_ref[xo + c * n_v + e0] - x_ref[xo + c * n_v + e1] for c in range(3)]
            length = jnp.sqrt(_refine._sq(de) + 1e-12)
            s = jnp.where(length >= rest, 1.0, -1.0) * ew / length
            at_0, at_1 = vid == e0[None, :], vid == e1[None, :]
            g = []
            for c in range(3):
                gl = (s * de[c])[None, :]
                edge_tile = jnp.where(at_0, gl, 0.0) - jnp.where(at_1, gl, 0.0)
                g.append(jnp.sum(acc[c], axis=1) + jnp.sum(edge_tile, axis=1))
            lr = sched_ref[it]
            bc1, bc2 = sched_ref[num_iters + it], sched_ref[2 * num_iters + it]
            m = [_B1 * mc + (1.0 - _B1) * gc for mc, gc in zip(m, g, strict=True)]
            v = [_B2 * vc + (1.0 - _B2) * gc * gc for vc, gc in zip(v, g, strict=True)]
            xs = [
                xc - lr * (mc / bc1) / (jnp.sqrt(vc / bc2) + _EPS)
                for xc, mc, vc in zip(xs, m, v, strict=True)
            ]
            barrier()  # every gather of this iteration done before the coordinates move
            for c in range(3):
                x_ref[pl.ds(xo + c * n_v, n_v)] = xs[c]
            return xs, m, v

        jax.lax.fori_loop(0, num_iters, step, (xs0, [zeros] * 3, [zeros] * 3))

    return kernel


def _schedule(learning_rate, num_iters: int) -> jax.Array:
    """(3 * num_iters,) per-iteration step size (optax's cosine decay, as `refine`
    uses it) and Adam's two bias corrections."""
    sched = optax.cosine_decay_schedule(learning_rate, num_iters)
    it = jnp.arange(num_iters)
    lr = jax.vmap(sched)(it).astype(jnp.float32)
    t = (it + 1).astype(jnp.float32)
    return jnp.concatenate([lr, 1.0 - _B1**t, 1.0 - _B2**t])


def _fused_core(x0, edges, points, point_mask, segments, segment_mask, params,
                num_iters, num_candidates, max_omega, interpret, num_warps=4,
                chunk=CHUNK):  # fmt: skip
    """Batched `refine._candidate_refine` as one Pallas kernel: (x_fit (B, V, 3),
    energy at x0 (B,), energy at x_fit (B,), n_end, n_omega, n_used (B,))."""
    n_b, n_v = x0.shape[0], x0.shape[1]
    n_e = edges.shape[0]

    def setup(x, p, pm, s, sm):
        _, _, n_end, n_omega, n_used, a = _refine._candidate_problem(
            x, edges, p, pm, s, sm, params, num_candidates, max_omega
        )
        return a, n_end, n_omega, n_used

    arrays, n_end, n_omega, n_used = jax.vmap(setup)(x0, points, point_mask, segments, segment_mask)
    n_pts, k = arrays["w"].shape[1], arrays["ia"].shape[1]
    pn, vn, en = _pallas.next_pow2(n_pts), _pallas.next_pow2(n_v), _pallas.next_pow2(n_e)

    def pad(a, n, axis=-1):
        widths = [(0, 0)] * a.ndim
        widths[axis] = (0, n - a.shape[axis])
        return jnp.pad(a, widths)

    f32 = jnp.float32
    pts = pad(jnp.stack(arrays["p"], 1).astype(f32), pn).reshape(-1)  # (B, 3, pn)
    w = pad(arrays["w"].astype(f32), pn).reshape(-1)  # padded points weigh 0
    ia = pad(arrays["ia"].astype(jnp.int32), pn).reshape(-1)  # (B, k, pn)
    ib = pad(arrays["ib"].astype(jnp.int32), pn).reshape(-1)
    xs0 = pad(jnp.swapaxes(x0, 1, 2).astype(f32), vn).reshape(-1)  # (B, 3, vn)
    e = pad(edges.T.astype(jnp.int32), en).reshape(-1)  # (2, en); padding: edge (0, 0)
    rest = pad(arrays["rest"].astype(f32), en).reshape(-1)
    lam = jnp.broadcast_to(arrays["lam_len"], (n_b,)).astype(f32)
    ew = pad(jnp.broadcast_to(lam[:, None], (n_b, n_e)), en).reshape(-1)  # 0 on padding
    sched = _schedule(params.learning_rate, num_iters)
    n_slots = 2 * segments.shape[1]  # the endpoint slots come first, then the points
    if max_omega is not None and max_omega < points.shape[1]:  # Omega compacted, as
        active = (n_slots + n_used).astype(jnp.int32)  # refine does: later slots weigh 0
    else:
        active = jnp.full((n_b,), n_pts, jnp.int32)
    call_kw = _pallas.call_kwargs(interpret, num_warps)
    x_flat = pl.pallas_call(
        _kernel(num_iters, k, pn, vn, en, min(chunk, pn), interpret),
        out_shape=jax.ShapeDtypeStruct((n_b * 3 * vn,), f32),
        grid=(n_b,),
        **call_kw,
    )(pts, w, ia, ib, xs0, e, rest, ew, sched, active)
    x_fit = jnp.swapaxes(x_flat.reshape(n_b, 3, vn)[:, :, :n_v], 1, 2)

    def energies(a, x, xf):  # from the setup's arrays, without a second dense pass
        split = lambda y: [y[:, i] for i in range(3)]  # noqa: E731
        return (_refine.candidate_energy(a, edges, split(x)),
                _refine.candidate_energy(a, edges, split(xf)))  # fmt: skip

    e_init, e_fit = jax.vmap(energies)(arrays, x0, x_fit)
    return x_fit, e_init, e_fit, n_end, n_omega, n_used


@functools.partial(
    jax.jit,
    static_argnames=("num_iters", "num_candidates", "max_omega", "interpret", "num_warps", "chunk"),
)
def refine_skeletons_fused(
    x_raw: jax.Array,
    edges: jax.Array,
    points: jax.Array,
    point_mask: jax.Array,
    segments: jax.Array,
    segment_mask: jax.Array,
    params: RefineParams = RefineParams(),
    num_iters: int = 50,
    num_candidates: int = 8,
    max_omega: int | None = 512,
    interpret: bool = False,
    num_warps: int | None = None,
    chunk: int = CHUNK,
) -> RefineResult:
    """`refine_skeleton` (candidates method) for a batch, as one GPU kernel.

    Args: those of `refine_skeleton` with a leading batch axis B on x_raw (B, V, 3),
    points (B, Np, 3), point_mask (B, Np), segments (B, Ns, 2, 3) and segment_mask
    (B, Ns); ``edges`` (E, 2) and the traced ``params`` are shared by the batch.
    ``interpret``: run the kernel in Pallas's interpreter (any backend; slow).
    ``num_warps`` (Triton warps per program; None: 8 up to `SMALL_BATCH` skeletons,
    else 4) and ``chunk`` (points per one-hot reduction, a power of 2) change the
    speed only, not the result.

    Returns:
        `RefineResult` with a leading batch axis on every field; the same result as
        ``jax.vmap(refine_skeleton)`` up to the order of floating-point sums.

    Example:
        >>> res = refine_skeletons_fused(x_raw, sk.edges, pts, pmask, segs, smask)
        >>> res.x.shape
        (256, 46, 3)
    """
    n_b = check_shape("x_raw", x_raw, ("B", "V", 3))["B"]
    n_p = check_shape("points", points, (n_b, "Np", 3))["Np"]
    n_s = check_shape("segments", segments, (n_b, "Ns", 2, 3))["Ns"]
    check_shape("point_mask", point_mask, (n_b, n_p))
    check_shape("segment_mask", segment_mask, (n_b, n_s))
    _refine._check_inputs(x_raw[0], edges, points[0], point_mask[0], segments[0],
                          segment_mask[0], "candidates")  # fmt: skip
    _refine._check_static(num_iters, num_candidates, max_omega)
    if num_warps is None:
        num_warps = 8 if n_b <= SMALL_BATCH else 4
    for name, v in (("chunk", chunk), ("num_warps", num_warps)):
        if not isinstance(v, int) or v < 1 or v & (v - 1):
            raise ValueError(f"{name} must be a power of 2, got {v!r}")
    raw_ok = jnp.all(jnp.isfinite(x_raw), (1, 2))
    x0 = jnp.where(raw_ok[:, None, None], x_raw, 0.0)
    x_fit, e0, e_fit, n_end, n_omega, n_used = _fused_core(
        x0, edges, points, point_mask, segments, segment_mask, params, num_iters,
        num_candidates, max_omega, interpret, num_warps, chunk,
    )  # fmt: skip
    return _refine._result(raw_ok, x_raw, x_fit, e0, e_fit, n_end, n_omega, n_used)

"""The candidate-edge Eq. 13 refinement as one GPU kernel (Pallas, Triton backend).

On a GPU the XLA form of `refine._candidate_refine` runs its set-up (the dense pass
for Omega and the candidates, the compaction, top-k) and each of its 50 Adam
iterations as chains of small kernels and waits on every launch. Here one program
per skeleton does all of it: it compacts the valid seam endpoints and the first
``max_omega`` points of Omega into slots, finds each slot's k nearest edges at X~,
evaluates the energy, runs every iteration and evaluates the energy again. The
vertex coordinates, slots and candidates live in output buffers that the program's
threads share between barriers; each iteration adds the gradient contributions into
one vertex-by-slot tile per coordinate by one-hot selects and sums it once, skips
the slot chunks past the last active slot, and carries Adam's moments in registers.
It minimises the same energy from the same inputs as `refine._candidate_refine`;
the two differ only in the order of floating-point sums.

For small batches (``split_setup``) the set-up's dense part, every item's Omega flag
and k nearest edges, runs first as a kernel of its own over many programs
(`_prepass_kernel`), since one program on one SM spent most of the set-up there; the
main kernel then compacts the flagged items and copies their candidates.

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
CHUNK = 128  # slots per one-hot reduction (a (V, CHUNK) tile per coordinate), batch > 16
DENSE_CHUNK = 64  # observed points per step of the dense pass that finds Omega
#: batches up to this size run the small-batch settings below by default (the kernel
#: then has one program per skeleton on an SM of its own, so its latency is the time)
SMALL_BATCH = 16
#: small-batch defaults: slots per chunk, and chunks of slots whose data stay in
#: registers through the loop. One H100, batch 1, 50 iterations, 4 alternating
#: rounds: 4 warps / chunk 64 / 4 held 0.51-0.55 ms, 8 warps / 128 / 2 held
#: 0.57-0.63, 16 warps 0.66-0.77, the XLA loop 0.85-0.92. On an H200 (2026-12-25) 4 /
#: 64 with none held was as fast or faster than 4 or 2 held (0.26 against 0.29 ms on
#: the device, rendered inputs) and compiled in 14 instead of 66 s, so none are held
#: by default; ``held_chunks`` keeps the option (docs/benchmarks.md). Larger
#: batches: 4 warps, CHUNK, none held.
SMALL_CHUNK = 64
HELD_CHUNKS = 0
PRE_BLOCK = 64  # items (seam endpoints, then observed points) per pre-pass program
_NPAR = 4  # lambda_seg, lambda_pcd, lambda_len / E, delta ** 2; then the schedule
SCAN = 2048  # points (or endpoints) placed by one prefix sum in the compaction
_ROUNDS = 4  # incident edges per vertex held in registers (the T-shirts have at most 4)


def _finite(cs):
    return jnp.isfinite(cs[0]) & jnp.isfinite(cs[1]) & jnp.isfinite(cs[2])


def _x_tilde(xr_ref, b, n_v, vn):
    """Vertex ids (vn,), whether X~ is finite, and X~ (3 x (vn,), zeros when not)."""
    vid = jnp.arange(vn, dtype=jnp.int32)
    vq = jnp.minimum(vid, n_v - 1)
    xr = [xr_ref[b * n_v * 3 + 3 * vq + c] for c in range(3)]
    raw_ok = jnp.min(jnp.where((vid < n_v) & ~_finite(xr), 0, 1)) > 0
    return vid, raw_ok, [jnp.where((vid < n_v) & raw_ok, c, 0.0) for c in xr]


def _edge_ends(e_ref, n_e, en):
    """Edge ids (en,), which are real, and their two ends (padding: edge (0, 0))."""
    eid = jnp.arange(en, dtype=jnp.int32)
    ereal = eid < n_e
    eq = jnp.minimum(eid, n_e - 1)
    return eid, ereal, jnp.where(ereal, e_ref[2 * eq], 0), jnp.where(ereal, e_ref[2 * eq + 1], 0)


def _dense_d2(pc, ea, eb, ereal):
    """(m,) x 3 points against the edges (ea, eb) -> (m, en) squared distances."""
    _, dv = _refine._soa_segments([c[:, None] for c in pc], [c[None, :] for c in ea],
                                  [c[None, :] for c in eb])  # fmt: skip
    return jnp.where(ereal[None, :], _refine._sq(dv), float("inf"))


def _nearest_edges(d2, k, eid, en, n_e, e_ref):
    """The k nearest edges per row of d2 (ties to the lower edge, as `lax.top_k`),
    by k rounds of a minimum: k pairs of (m,) end indices."""
    out = []
    for _ in range(k):
        j = jnp.min(jnp.where(d2 == jnp.min(d2, axis=1)[:, None], eid[None, :], en), 1)
        j = jnp.minimum(j, n_e - 1)
        out.append((e_ref[2 * j], e_ref[2 * j + 1]))
        d2 = jnp.where(eid[None, :] == j[:, None], float("inf"), d2)
    return out


def _endpoint(q, b, n_q, s_ref, sm_ref):
    """Seam endpoints q (m,) of skeleton b: whether each is valid (q < Q, its segment
    unmasked, finite) and its coordinates (3 x (m,))."""
    qq = jnp.minimum(q, n_q - 1)
    pc = [s_ref[(b * n_q + qq) * 3 + c] for c in range(3)]
    return (q < n_q) & (sm_ref[b * (n_q // 2) + qq // 2] != 0) & _finite(pc), pc


def _observed(q, b, n_p, p_ref, pm_ref):
    """Observed points q (m,) of skeleton b: whether each is valid (q < Np, unmasked,
    finite) and its coordinates (3 x (m,), zeros where not valid)."""
    qq = jnp.minimum(q, n_p - 1)
    pc = [p_ref[(b * n_p + qq) * 3 + c] for c in range(3)]
    m = (q < n_p) & (pm_ref[b * n_p + qq] != 0) & _finite(pc)
    return m, [jnp.where(m, c, 0.0) for c in pc]


def _item(q, b, n, s_ref, sm_ref, p_ref, pm_ref):
    """Item q of skeleton b (q < Q: seam endpoint q, else observed point q - Q): its
    coordinates (3 x (m,)) and whether it is a valid endpoint, or a valid point."""
    me, pe = _endpoint(q, b, n["Q"], s_ref, sm_ref)
    mp, pp = _observed(jnp.maximum(q - n["Q"], 0), b, n["Np"], p_ref, pm_ref)
    mp = mp & (q >= n["Q"])
    return [jnp.where(q < n["Q"], e, c) for e, c in zip(pe, pp, strict=True)], me, mp


def _prepass_kernel(k, n, block):
    """The set-up's dense part, spread over a (B, items / block) grid: for each item
    (the seam endpoints, then the observed points) whether it enters the energy (a
    valid endpoint, or an Omega point) and its k nearest edges at X~."""
    n_v, n_e, vn, en, rows = n["V"], n["E"], n["vn"], n["en"], n["rows"]

    def kernel(xr_ref, e_ref, p_ref, pm_ref, s_ref, sm_ref, par_ref, fl_ref, ca_ref, cb_ref):
        b, c = pl.program_id(0), pl.program_id(1)
        _, raw_ok, _ = _x_tilde(xr_ref, b, n_v, vn)
        eid, ereal, e0, e1 = _edge_ends(e_ref, n_e, en)
        ea = [jnp.where(raw_ok, xr_ref[b * n_v * 3 + 3 * e0 + i], 0.0) for i in range(3)]
        eb = [jnp.where(raw_ok, xr_ref[b * n_v * 3 + 3 * e1 + i], 0.0) for i in range(3)]
        q = c * block + jnp.arange(block, dtype=jnp.int32)
        pc, me, mp = _item(q, b, n, s_ref, sm_ref, p_ref, pm_ref)
        d2 = _dense_d2(pc, ea, eb, ereal)
        keep = me | (mp & (jnp.min(d2, axis=1) < par_ref[3]))
        fl_ref[pl.ds(b * rows + c * block, block)] = keep.astype(jnp.int32)

        def top_k(i, carry):  # only in blocks where an item is kept
            for r, (ia, ib) in enumerate(_nearest_edges(d2, k, eid, en, n_e, e_ref)):
                ca_ref[pl.ds((b * k + r) * rows + c * block, block)] = ia
                cb_ref[pl.ds((b * k + r) * rows + c * block, block)] = ib
            return carry

        jax.lax.fori_loop(0, jnp.max(keep.astype(jnp.int32)), top_k, 0)

    return kernel


def _kernel(num_iters, k, n, chunk, dense_chunk, interpret, pre, held=0):
    """The kernel for one skeleton per program; ``n`` holds the static sizes: V, E,
    Np, the endpoint count Q = 2 Ns, the kept Omega points K, their padded forms vn,
    en, npp (powers of 2) and the slot capacity sl (a power of 2 > Q + K).

    Set-up, as `refine._candidate_problem` does it: the valid seam endpoints are
    compacted into the first slots, then the first K points of Omega (a dense pass
    over the observed points at X~ writes one flag per point; one prefix sum per
    `SCAN` points places them), and each slot's k nearest edges at X~ are found by k
    rounds of a minimum over all edges (ties to the lower edge, as `lax.top_k`).
    Slots, candidates, flags and coordinates live in output buffers, which the
    program's threads share through global memory between barriers. With ``pre``
    the flags and every item's candidates come from `_prepass_kernel` instead; the
    compaction then also records each slot's item, and each slot copies that item's
    candidates.

    Per iteration: for each chunk of ``chunk`` slots, the nearest of its k candidate
    edges and its gradient contributions, added into one (vn, chunk) tile per
    coordinate by one-hot selects; the tiles are summed over their slots once per
    iteration (deterministic, unlike atomics). The edge-length term is taken per
    vertex, one incident edge per round (rounds found once, in order of edge index),
    so it needs no tile. Then Adam's update. The energy is evaluated before and
    after."""
    barrier = _pallas.barrier(interpret)
    n_v, n_e, n_p, n_q, n_k = n["V"], n["E"], n["Np"], n["Q"], n["K"]
    vn, en, npp, sl = n["vn"], n["en"], n["npp"], n["sl"]
    dump = sl - 1  # where the compaction sends what it does not keep: never a slot
    f32, i32 = jnp.float32, jnp.int32
    scan_q, scan_p = min(SCAN, _pallas.next_pow2(n_q)), min(SCAN, npp)

    def kernel(*refs):
        xr_ref, e_ref, p_ref, pm_ref, s_ref, sm_ref, par_ref = refs[:7]
        fli_ref, cai_ref, cbi_ref = refs[7:10] if pre else (None,) * 3
        x_ref, st_ref, sp_ref, ia_ref, ib_ref, fl_ref, nb_ref, rl_ref = refs[10 if pre else 7 :]
        # fl_ref: the Omega flags (npp per skeleton), or with ``pre`` each slot's item
        b = pl.program_id(0)
        xo, so, co, io = b * 3 * vn, b * 3 * sl, b * k * sl, b * en * vn
        fo, po = b * (sl if pre else npp), b * n.get("rows", 0)
        vid, raw_ok, xs0 = _x_tilde(xr_ref, b, n_v, vn)
        for c in range(3):
            x_ref[pl.ds(xo + c * vn, vn)] = xs0[c]
        eid, ereal, e0, e1 = _edge_ends(e_ref, n_e, en)  # padding: edge (0, 0), weight 0
        lam_seg, lam_pcd, lam_len, delta2 = (par_ref[i] for i in range(_NPAR))
        ew = jnp.where(ereal, lam_len, 0.0)
        barrier()
        ea = [x_ref[xo + c * vn + e0] for c in range(3)]  # the edges at X~
        eb = [x_ref[xo + c * vn + e1] for c in range(3)]
        rest = jnp.sqrt(_refine._sq([u - v for u, v in zip(ea, eb, strict=True)]))

        def dense_d2(pc):  # (m,) x 3 points -> (m, en) squared distances at X~
            return _dense_d2(pc, ea, eb, ereal)

        def compact(dest_base, count, keep, pc, item):
            """Slots for the kept lanes, in order, after ``dest_base + count``."""
            rank = count + jnp.cumsum(keep.astype(i32)) - 1
            dest = jnp.where(keep, dest_base + rank, dump)
            for c in range(3):
                sp_ref[so + c * sl + dest] = pc[c]
            if pre:
                fl_ref[fo + dest] = item

        def ends_step(ci, count):  # the valid seam endpoints, in order
            q = ci * scan_q + jnp.arange(scan_q, dtype=i32)
            m, pc = _endpoint(q, b, n_q, s_ref, sm_ref)
            if pre:  # the pre-pass's flag: the same test
                m = (q < n_q) & (fli_ref[po + jnp.minimum(q, n_q - 1)] != 0)
            compact(0, count, m, pc, q)
            return count + jnp.sum(m.astype(i32))

        n_end = jax.lax.fori_loop(0, pl.cdiv(n_q, scan_q), ends_step, jnp.int32(0))

        def observed(q):
            return _observed(q, b, n_p, p_ref, pm_ref)

        def flag_step(ci, carry):  # Omega: observed points within delta of X~
            q = ci * dense_chunk + jnp.arange(dense_chunk, dtype=i32)
            m, pc = observed(q)
            om = m & (jnp.min(dense_d2(pc), axis=1) < delta2)
            fl_ref[pl.ds(fo + ci * dense_chunk, dense_chunk)] = om.astype(i32)
            return carry

        if not pre:
            jax.lax.fori_loop(0, pl.cdiv(n_p, dense_chunk), flag_step, 0)
            barrier()

        def omega_step(ci, count):  # the first K points of Omega, in order
            q = ci * scan_p + jnp.arange(scan_p, dtype=i32)
            _, pc = observed(q)
            if pre:
                om = (q < n_p) & (fli_ref[po + n_q + jnp.minimum(q, n_p - 1)] != 0)
            else:
                om = (q < n_p) & (fl_ref[pl.ds(fo + ci * scan_p, scan_p)] != 0)
            rank = count + jnp.cumsum(om.astype(i32)) - 1
            compact(n_end, count, om & (rank < n_k), pc, n_q + q)
            return count + jnp.sum(om.astype(i32))

        n_omega = jax.lax.fori_loop(0, pl.cdiv(n_p, scan_p), omega_step, jnp.int32(0))
        n_used = jnp.minimum(n_omega, n_k)
        n_act = n_end + n_used
        n_chunks = (n_act + (chunk - 1)) // chunk
        w_end = lam_seg / jnp.maximum(n_end, 1).astype(f32)
        w_pts = lam_pcd / jnp.maximum(n_used, 1).astype(f32)
        vcol = vid[:, None]

        # each vertex's incident edges, one per round: the other end and rest length.
        # A vertex with fewer edges than rounds gets itself as the other end there:
        # its difference vector is 0, so that round adds nothing to its gradient.
        inc = ((vcol == e0[None, :]) | (vcol == e1[None, :])) & ereal[None, :]
        inc = inc.astype(i32)
        max_deg = jnp.max(jnp.sum(inc, axis=1))

        def incidence_round(d, tile):
            j = jnp.min(jnp.where(tile > 0, eid[None, :], en), axis=1)
            has = j < en
            jj = jnp.minimum(j, n_e - 1)
            ej0, ej1 = e_ref[2 * jj], e_ref[2 * jj + 1]
            u = jnp.where(has, jnp.where(ej0 == vid, ej1, ej0), vid)
            nb_ref[pl.ds(io + d * vn, vn)] = u
            # |X~_v - X~_u| is that edge's rest length (x_ref still holds X~)
            r = jnp.sqrt(_refine._sq([c - x_ref[xo + i * vn + u] for i, c in enumerate(xs0)]))
            rl_ref[pl.ds(io + d * vn, vn)] = r
            return jnp.where(eid[None, :] == j[:, None], 0, tile)

        jax.lax.fori_loop(0, jnp.maximum(max_deg, _ROUNDS), incidence_round, inc)
        barrier()

        def neighbour(d):  # round d: (other end (vn,), rest length (vn,))
            return nb_ref[pl.ds(io + d * vn, vn)], rl_ref[pl.ds(io + d * vn, vn)]

        rounds = [neighbour(d) for d in range(_ROUNDS)]  # held in registers

        def edge_grad(xs, u, r, g):
            """Round (u, r)'s contribution to every vertex's length-term gradient,
            d|L - rest|/dL as `refine.length_slope` has it (0 at the kink), times dL/dx."""
            dx = [c - x_ref[xo + i * vn + u] for i, c in enumerate(xs)]
            length = jnp.sqrt(_refine._sq(dx) + 1e-12)
            s = _refine.length_slope(length - r) * lam_len / length
            return [gc + s * dc for gc, dc in zip(g, dx, strict=True)]

        def cand_chunk(ci, carry):  # each slot's k nearest edges at X~
            off = ci * chunk
            act = off + jnp.arange(chunk, dtype=i32) < n_act
            pc = [jnp.where(act, sp_ref[pl.ds(so + c * sl + off, chunk)], 0.0) for c in range(3)]
            for c in range(3):  # past the last slot: zeros, not stale memory
                sp_ref[pl.ds(so + c * sl + off, chunk)] = pc[c]
            if pre:  # the slot's item's candidates, from the pre-pass
                item = jnp.where(act, fl_ref[pl.ds(fo + off, chunk)], 0)
                ends = [(cai_ref[(b * k + r) * n["rows"] + item],
                         cbi_ref[(b * k + r) * n["rows"] + item]) for r in range(k)]  # fmt: skip
            else:
                ends = _nearest_edges(dense_d2(pc), k, eid, en, n_e, e_ref)
            for r, (ia, ib) in enumerate(ends):  # past the last slot: edge (0, 0)
                ia_ref[pl.ds(co + r * sl + off, chunk)] = jnp.where(act, ia, 0)
                ib_ref[pl.ds(co + r * sl + off, chunk)] = jnp.where(act, ib, 0)
            return carry

        # the held chunks too, so that their slots past the last are zeros and edge (0, 0)
        jax.lax.fori_loop(0, jnp.maximum(n_chunks, held), cand_chunk, 0)
        barrier()
        tile0 = jnp.zeros((vn, chunk), f32)

        def slots(ci):
            """Chunk ci's slots: weights (chunk,), coordinates 3 x (chunk,) and the k
            candidates' end pairs; fixed for the whole loop."""
            off = ci * chunk
            slot = off + jnp.arange(chunk, dtype=i32)
            w = jnp.where(slot < n_end, w_end, jnp.where(slot < n_act, w_pts, 0.0))
            px = [sp_ref[pl.ds(so + c * sl + off, chunk)] for c in range(3)]
            cands = [(ia_ref[pl.ds(co + j * sl + off, chunk)],
                      ib_ref[pl.ds(co + j * sl + off, chunk)]) for j in range(k)]  # fmt: skip
            return w, px, cands

        def nearest(data):
            """Per slot of one chunk's ``slots`` data: weight, nearest candidate's ends,
            t, p - q, d^2."""
            w, px, cands = data
            best = None
            for ia, ib in cands:
                a = [x_ref[xo + c * vn + ia] for c in range(3)]
                bb = [x_ref[xo + c * vn + ib] for c in range(3)]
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
            return w, *best

        def energy():
            def chunk_energy(ci, acc):
                w, d2 = nearest(slots(ci))[:2]
                return acc + jnp.sum(w * d2)

            e_pts = jax.lax.fori_loop(0, n_chunks, chunk_energy, jnp.float32(0.0))
            de = [x_ref[xo + c * vn + e0] - x_ref[xo + c * vn + e1] for c in range(3)]
            length = jnp.sqrt(_refine._sq(de) + 1e-12)
            return e_pts + jnp.sum(ew * jnp.abs(length - rest))

        e_init = energy()

        def add_chunk(acc, near):
            w, _, ia, ib, t, dv = near
            # an edge's two ends differ, so each tile entry takes at most one of them
            at_a, at_b = vcol == ia[None, :], vcol == ib[None, :]
            # one weight per (vertex, slot) for the three coordinates: 1 - t at the
            # first end, t at the second; times dE/dq for the slot's closest point q
            wt = jnp.where(at_a, 1.0 - t[None, :], jnp.where(at_b, t[None, :], 0.0))
            return [acc[c] + wt * (-2.0 * w * dv[c])[None, :] for c in range(3)]

        # the first ``held`` chunks' slot data, read once and kept in registers for
        # every iteration (chunks past the last active slot have weight 0: they add 0)
        held_data = [slots(ci) for ci in range(held)]

        def step(it, carry):
            xs, m, v = carry
            barrier()  # this iteration's coordinates visible to every thread
            acc = [tile0] * 3
            for data in held_data:
                acc = add_chunk(acc, nearest(data))
            acc = jax.lax.fori_loop(
                held, jnp.maximum(n_chunks, held),
                lambda ci, acc: add_chunk(acc, nearest(slots(ci))), acc,
            )  # fmt: skip
            g = [jnp.sum(a, axis=1) for a in acc]
            for u, r in rounds:
                g = edge_grad(xs, u, r, g)
            g = jax.lax.fori_loop(  # vertices with more than _ROUNDS edges, if any
                _ROUNDS, max_deg, lambda d, g: edge_grad(xs, *neighbour(d), g), g
            )
            lr = par_ref[_NPAR + it]
            bc1, bc2 = par_ref[_NPAR + num_iters + it], par_ref[_NPAR + 2 * num_iters + it]
            m = [_B1 * mc + (1.0 - _B1) * gc for mc, gc in zip(m, g, strict=True)]
            v = [_B2 * vc + (1.0 - _B2) * gc * gc for vc, gc in zip(v, g, strict=True)]
            xs = [
                xc - lr * (mc / bc1) / (jnp.sqrt(vc / bc2) + _EPS)
                for xc, mc, vc in zip(xs, m, v, strict=True)
            ]
            barrier()  # every gather of this iteration done before the coordinates move
            for c in range(3):
                x_ref[pl.ds(xo + c * vn, vn)] = xs[c]
            return xs, m, v

        zeros = jnp.zeros((vn,), f32)
        jax.lax.fori_loop(0, num_iters, step, (xs0, [zeros] * 3, [zeros] * 3))
        barrier()
        e_fit = energy()
        stats = [e_init, e_fit, n_end.astype(f32), n_omega.astype(f32), n_used.astype(f32),
                 raw_ok.astype(f32)]  # fmt: skip
        sid = jnp.arange(8, dtype=i32)
        row = jnp.zeros((8,), f32)
        for i, val in enumerate(stats):
            row = jnp.where(sid == i, val, row)
        st_ref[pl.ds(b * 8, 8)] = row

    return kernel


def _schedule(learning_rate, num_iters: int) -> jax.Array:
    """(3 * num_iters,) per-iteration step size (optax's cosine decay, as `refine`
    uses it) and Adam's two bias corrections."""
    sched = optax.cosine_decay_schedule(learning_rate, num_iters)
    it = jnp.arange(num_iters)
    lr = jax.vmap(sched)(it).astype(jnp.float32)
    t = (it + 1).astype(jnp.float32)
    return jnp.concatenate([lr, 1.0 - _B1**t, 1.0 - _B2**t])


def _fused_core(x_raw, edges, points, point_mask, segments, segment_mask, params,
                num_iters, num_candidates, max_omega, interpret, num_warps=4,
                chunk=CHUNK, dense_chunk=DENSE_CHUNK, split=False, held=0):  # fmt: skip
    """Batched `refine._candidate_refine`, set-up included, as one Pallas kernel (two
    with ``split``: `_prepass_kernel` first): (x_fit (B, V, 3), raw_ok, energy at x0,
    energy at x_fit, n_end, n_omega, n_used (B,) each)."""
    n_b, n_v = x_raw.shape[0], x_raw.shape[1]
    n_e = edges.shape[0]
    f32, i32 = jnp.float32, jnp.int32
    if points.shape[1] == 0 or segments.shape[1] == 0:  # a masked dummy: no empty refs
        if points.shape[1] == 0:
            points, point_mask = jnp.zeros((n_b, 1, 3)), jnp.zeros((n_b, 1), bool)
        if segments.shape[1] == 0:
            segments, segment_mask = jnp.zeros((n_b, 1, 2, 3)), jnp.zeros((n_b, 1), bool)
    n_p, n_q = points.shape[1], 2 * segments.shape[1]
    n_k = n_p if max_omega is None else min(max_omega, n_p)
    n = {"V": n_v, "E": n_e, "Np": n_p, "Q": n_q, "K": n_k}
    n.update(vn=_pallas.next_pow2(n_v), en=_pallas.next_pow2(n_e),
             npp=_pallas.next_pow2(n_p), sl=_pallas.next_pow2(n_q + n_k + 1))  # fmt: skip
    k = min(num_candidates, n_e)
    chunk = min(chunk, n["sl"])
    dense_chunk = min(dense_chunk, _pallas.next_pow2(n_p))
    par = jnp.concatenate([
        jnp.stack([params.lambda_seg, params.lambda_pcd, params.lambda_len / n_e,
                   jnp.asarray(params.delta) ** 2]).astype(f32),
        _schedule(params.learning_rate, num_iters),
    ])  # fmt: skip
    inputs = (
        x_raw.astype(f32).reshape(-1),
        edges.astype(i32).reshape(-1),
        points.astype(f32).reshape(-1),
        point_mask.astype(i32).reshape(-1),
        segments.astype(f32).reshape(-1),
        segment_mask.astype(i32).reshape(-1),
        par,
    )
    if split:  # each item's flag and candidates, by blocks of PRE_BLOCK items
        blocks = pl.cdiv(n_q + n_p, PRE_BLOCK)
        n["rows"] = rows = blocks * PRE_BLOCK
        inputs += tuple(pl.pallas_call(
            _prepass_kernel(k, n, PRE_BLOCK),
            out_shape=(jax.ShapeDtypeStruct((n_b * rows,), i32),
                       *[jax.ShapeDtypeStruct((n_b * k * rows,), i32)] * 2),
            grid=(n_b, blocks),
            name="s2g_refine_prepass",
            **_pallas.call_kwargs(interpret, 4),
        )(*inputs))  # fmt: skip
    vn, en, sl = n["vn"], n["en"], n["sl"]
    out_shape = (
        jax.ShapeDtypeStruct((n_b * 3 * vn,), f32),  # coordinates, x y z blocks of vn
        jax.ShapeDtypeStruct((n_b * 8,), f32),  # energies, counts, raw_ok
        jax.ShapeDtypeStruct((n_b * 3 * sl,), f32),  # slot coordinates (scratch)
        jax.ShapeDtypeStruct((n_b * k * sl,), i32),  # candidate edge ends (scratch)
        jax.ShapeDtypeStruct((n_b * k * sl,), i32),
        # Omega flags, or with the pre-pass each slot's item (scratch)
        jax.ShapeDtypeStruct((n_b * (sl if split else n["npp"]),), i32),
        jax.ShapeDtypeStruct((n_b * en * vn,), i32),  # incident edges' other ends
        jax.ShapeDtypeStruct((n_b * en * vn,), f32),  # their rest lengths
    )
    x_flat, st = pl.pallas_call(
        _kernel(num_iters, k, n, chunk, dense_chunk, interpret, split, min(held, sl // chunk)),
        out_shape=out_shape,
        grid=(n_b,),
        name="s2g_refine_skeletons",
        **_pallas.call_kwargs(interpret, num_warps),
    )(*inputs)[:2]
    x_fit = jnp.swapaxes(x_flat.reshape(n_b, 3, vn)[:, :, :n_v], 1, 2)
    st = st.reshape(n_b, 8)
    return x_fit, st[:, 5] > 0.5, st[:, 0], st[:, 1], st[:, 2], st[:, 3], st[:, 4]


@functools.partial(
    jax.jit,
    static_argnames=(
        "num_iters",
        "num_candidates",
        "max_omega",
        "interpret",
        "num_warps",
        "chunk",
        "dense_chunk",
        "split_setup",
        "held_chunks",
    ),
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
    num_candidates: int = 4,
    max_omega: int | None = 256,
    interpret: bool = False,
    num_warps: int = 4,
    chunk: int | None = None,
    dense_chunk: int = DENSE_CHUNK,
    split_setup: bool | None = None,
    held_chunks: int | None = None,
) -> RefineResult:
    """`refine_skeleton` (candidates method) for a batch, as one GPU kernel.

    Args: those of `refine_skeleton` with a leading batch axis B on x_raw (B, V, 3),
    points (B, Np, 3), point_mask (B, Np), segments (B, Ns, 2, 3) and segment_mask
    (B, Ns); ``edges`` (E, 2) and the traced ``params`` are shared by the batch.
    ``interpret``: run the kernel in Pallas's interpreter (any backend; slow).
    ``num_warps`` (Triton warps per program), ``chunk`` (slots per one-hot
    reduction; None: `SMALL_CHUNK` up to `SMALL_BATCH` skeletons, else `CHUNK`) and
    ``dense_chunk`` (observed points per step of the pass that finds Omega), powers
    of 2, and ``split_setup`` (None: up to `SMALL_BATCH` skeletons) change the speed
    only, not the result: ``split_setup`` runs the set-up's dense part (Omega and
    each point's candidate edges) as a first kernel over many programs, so that a
    small batch uses more than one SM for it. ``held_chunks`` (None: `HELD_CHUNKS`
    up to `SMALL_BATCH` skeletons, else 0) is how many chunks of slots have their
    data (coordinates, candidate edges) read once before the loop and kept in
    registers, so that an iteration reads only the vertex coordinates for them;
    later chunks read theirs every iteration.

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
    check_shape("edges", edges, (None, 2))
    _refine._check_static(num_iters, num_candidates, max_omega)
    if chunk is None:
        chunk = SMALL_CHUNK if n_b <= SMALL_BATCH else CHUNK
    if split_setup is None:
        split_setup = n_b <= SMALL_BATCH
    if held_chunks is None:
        held_chunks = HELD_CHUNKS if n_b <= SMALL_BATCH else 0
    if not isinstance(held_chunks, int) or held_chunks < 0:
        raise ValueError(f"held_chunks must be an int >= 0, got {held_chunks!r}")
    for name, v in (("chunk", chunk), ("dense_chunk", dense_chunk), ("num_warps", num_warps)):
        if not isinstance(v, int) or v < 1 or v & (v - 1):
            raise ValueError(f"{name} must be a power of 2, got {v!r}")
    if n_b == 0:  # an empty batch: empty fields (a kernel grid cannot be empty)
        none = jnp.zeros((0,), bool)
        return _refine._result(none, x_raw, x_raw, *[jnp.zeros((0,), jnp.float32)] * 5)
    x_fit, raw_ok, e0, e_fit, n_end, n_omega, n_used = _fused_core(
        x_raw, edges, points, point_mask, segments, segment_mask, params, num_iters,
        num_candidates, max_omega, interpret, num_warps, chunk, dense_chunk, bool(split_setup),
        held_chunks,
    )  # fmt: skip
    return _refine._result(raw_ok, x_raw, x_fit, e0, e_fit, n_end, n_omega, n_used)

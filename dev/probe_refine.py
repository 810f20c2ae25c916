"""Dev probe (not shipped): where the fused refinement's time goes at batch 1 on a GPU.

Ablated copies of refine_fused._kernel (wrong results; timings only) and the XLA set-up
timed alone."""
import sys, time
import jax, jax.numpy as jnp, numpy as np
from jax.experimental import pallas as pl
sys.path.insert(0, "experiments")
from bench_geometry import rendered_inputs, KEYS
from s2g_jax import _pallas
from s2g_jax.geometry import refine as R, refine_fused as F
from s2g_jax.skeleton import tshirt_skeleton

INTERP = bool(int(__import__("os").environ.get("INTERP", "0")))
def kern(num_iters, k, n_p, n_v, n_e, chunk, gathers=True, tiles=True, points=True, edge=True, sched=True, bars=True):
    barrier = _pallas.barrier(INTERP) if bars else (lambda: None)
    def kernel(pts, w_ref, ia_ref, ib_ref, x0_ref, e_ref, rest_ref, ew_ref, sched_ref, cnt_ref, x_ref):
        b = pl.program_id(0)
        xo = b * 3 * n_v; po, co, eo = b * 3 * n_p, b * k * n_p, b * n_e
        n_chunks = (cnt_ref[b] + (chunk - 1)) // chunk if points else 0
        e0, e1 = e_ref[pl.ds(0, n_e)], e_ref[pl.ds(n_e, n_e)]
        rest, ew = rest_ref[pl.ds(eo, n_e)], ew_ref[pl.ds(eo, n_e)]
        xs0 = [x0_ref[pl.ds(xo + c * n_v, n_v)] for c in range(3)]
        for c in range(3):
            x_ref[pl.ds(xo + c * n_v, n_v)] = xs0[c]
        zeros = jnp.zeros((n_v,), jnp.float32); tile0 = jnp.zeros((n_v, chunk), jnp.float32)
        vid = jnp.arange(n_v, dtype=jnp.int32)[:, None]
        def points_chunk(ci, acc):
            off = ci * chunk
            px = [pts[pl.ds(po + c * n_p + off, chunk)] for c in range(3)]
            w = w_ref[pl.ds(b * n_p + off, chunk)]
            best = None
            for j in range(k):
                ia = ia_ref[pl.ds(co + j * n_p + off, chunk)]; ib = ib_ref[pl.ds(co + j * n_p + off, chunk)]
                if gathers:
                    a = [x_ref[xo + c * n_v + ia] for c in range(3)]; bb = [x_ref[xo + c * n_v + ib] for c in range(3)]
                else:
                    a = [px[c] + 0.01 * j for c in range(3)]; bb = [px[c] - 0.02 for c in range(3)]
                t, dv = R._soa_segments(px, a, bb); d2 = R._sq(dv)
                if best is None: best = (d2, ia, ib, t, dv)
                else:
                    closer = d2 < best[0]
                    best = (jnp.where(closer, d2, best[0]), jnp.where(closer, ia, best[1]), jnp.where(closer, ib, best[2]),
                            jnp.where(closer, t, best[3]), [jnp.where(closer, u, q) for u, q in zip(dv, best[4])])
            _, ia, ib, t, dv = best
            if not tiles:
                return [acc[c] + jnp.sum(w * dv[c] * t) for c in range(3)]
            at_a, at_b = vid == ia[None, :], vid == ib[None, :]
            out = []
            for c in range(3):
                gq = (-2.0 * w * dv[c])[None, :]
                out.append(acc[c] + jnp.where(at_a, (1.0 - t[None, :]) * gq, jnp.where(at_b, t[None, :] * gq, 0.0)))
            return out
        def step(it, carry):
            xs, m, v = carry
            barrier()
            init = [tile0] * 3 if tiles else [jnp.float32(0)] * 3
            acc = jax.lax.fori_loop(0, n_chunks, points_chunk, init)
            g = []
            if edge:
                de = [x_ref[xo + c * n_v + e0] - x_ref[xo + c * n_v + e1] for c in range(3)]
                length = jnp.sqrt(R._sq(de) + 1e-12)
                s = jnp.where(length >= rest, 1.0, -1.0) * ew / length
                at_0, at_1 = vid == e0[None, :], vid == e1[None, :]
            for c in range(3):
                gc = jnp.sum(acc[c], axis=1) if tiles else acc[c] + zeros
                if edge:
                    gl = (s * de[c])[None, :]
                    gc = gc + jnp.sum(jnp.where(at_0, gl, 0.0) - jnp.where(at_1, gl, 0.0), axis=1)
                g.append(gc)
            if sched:
                lr = sched_ref[it]; bc1, bc2 = sched_ref[num_iters + it], sched_ref[2 * num_iters + it]
            else:
                lr, bc1, bc2 = 1e-3, 0.5, 0.5
            m = [F._B1 * mc + (1.0 - F._B1) * gc for mc, gc in zip(m, g)]
            v = [F._B2 * vc + (1.0 - F._B2) * gc * gc for vc, gc in zip(v, g)]
            xs = [xc - lr * (mc / bc1) / (jnp.sqrt(vc / bc2) + F._EPS) for xc, mc, vc in zip(xs, m, v)]
            barrier()
            for c in range(3):
                x_ref[pl.ds(xo + c * n_v, n_v)] = xs[c]
            return xs, m, v
        jax.lax.fori_loop(0, num_iters, step, (xs0, [zeros] * 3, [zeros] * 3))
    return kernel

def prep(x0, edges, points, point_mask, segments, segment_mask, params, num_iters):
    def setup(x, p, pm, s, sm):
        _, _, n_end, n_omega, n_used, a = R._candidate_problem(x, edges, p, pm, s, sm, params, 8, 512)
        return a, n_end, n_omega, n_used
    arrays, n_end, n_omega, n_used = jax.vmap(setup)(x0, points, point_mask, segments, segment_mask)
    n_b, n_v = x0.shape[:2]; n_e = edges.shape[0]
    n_pts = arrays["w"].shape[1]
    pn, vn, en = _pallas.next_pow2(n_pts), _pallas.next_pow2(n_v), _pallas.next_pow2(n_e)
    def pad(a, n, axis=-1):
        widths = [(0, 0)] * a.ndim; widths[axis] = (0, n - a.shape[axis]); return jnp.pad(a, widths)
    f32 = jnp.float32
    pts = pad(jnp.stack(arrays["p"], 1).astype(f32), pn).reshape(-1)
    w = pad(arrays["w"].astype(f32), pn).reshape(-1)
    ia = pad(arrays["ia"].astype(jnp.int32), pn).reshape(-1); ib = pad(arrays["ib"].astype(jnp.int32), pn).reshape(-1)
    xs0 = pad(jnp.swapaxes(x0, 1, 2).astype(f32), vn).reshape(-1)
    e = pad(edges.T.astype(jnp.int32), en).reshape(-1)
    rest = pad(arrays["rest"].astype(f32), en).reshape(-1)
    lam = jnp.broadcast_to(arrays["lam_len"], (n_b,)).astype(f32)
    ew = pad(jnp.broadcast_to(lam[:, None], (n_b, n_e)), en).reshape(-1)
    sched = F._schedule(params.learning_rate, num_iters)
    active = (2 * segments.shape[1] + n_used).astype(jnp.int32)
    return (pts, w, ia, ib, xs0, e, rest, ew, sched, active), (pn, vn, en, n_b)

REPS = int(__import__("os").environ.get("REPS", "200"))
def timeit(f, *a, reps=None):
    reps = reps or REPS
    jax.block_until_ready(f(*a)); ts = []
    for _ in range(reps):
        t = time.perf_counter(); jax.block_until_ready(f(*a)); ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts))

def main():
    sk = tshirt_skeleton("M")
    xr, obs = rendered_inputs(1, 0)
    args = (xr, *[obs[k] for k in KEYS])
    params = R.RefineParams()
    print("device", jax.devices()[0].device_kind, jax.__version__, "active", None)
    rows = []
    for ni in (1,) if INTERP else (1, 50):
        pj = jax.jit(lambda *a: prep(a[0], sk.edges, *a[1:], params, ni)[0])
        kin = pj(*args); _, (pn, vn, en, nb) = prep(args[0], sk.edges, *args[1:], params, ni)
        if ni == 1: print("active slots", int(kin[-1][0]), "pn", pn)
        rows.append((f"setup+pad (XLA) it={ni}", timeit(pj, *args)))
        for w8 in (4, 8, 16):
            full = jax.jit(lambda *a, w8=w8: F.refine_skeletons_fused(a[0], sk.edges, *a[1:], num_iters=ni, num_warps=w8, interpret=INTERP).x)
            rows.append((f"NEW full fused w{w8} it={ni}", timeit(full, *args)))
            if INTERP: break
        fb = jax.jit(lambda *a: F.refine_skeletons_fused(a[0], sk.edges, *a[1:], num_iters=ni, interpret=INTERP).x)
        ab = tuple(jnp.repeat(v, 256, 0) for v in args)
        rows.append((f"NEW batch256 per skel it={ni}", timeit(fb, *ab, reps=20) / 256))
        xlaf = jax.jit(lambda *a: jax.vmap(lambda *o: R.refine_skeleton(o[0], sk.edges, *o[1:], num_iters=ni).x)(*a))
        rows.append((f"full XLA it={ni}", timeit(xlaf, *args)))
        variants = {"base": {}, "no_gather": dict(gathers=False), "no_tile": dict(tiles=False),
                    "no_points": dict(points=False), "no_edge": dict(edge=False), "no_sched": dict(sched=False),
                    "no_bars": dict(bars=False), "nothing": dict(points=False, edge=False, sched=False)}
        for chunk in (128,) if ni == 1 else (128, 256):
            for warps in (8,) if ni == 1 else (4, 8, 16):
                for name, kw in variants.items():
                    if (chunk != 128 or warps != 8) and name != "base": continue
                    try:
                        call = pl.pallas_call(kern(ni, 8, pn, vn, en, chunk, **kw),
                            out_shape=jax.ShapeDtypeStruct((nb * 3 * vn,), jnp.float32), grid=(nb,),
                            **_pallas.call_kwargs(INTERP, warps))
                        f = jax.jit(lambda *a: call(*a))
                        rows.append((f"kernel only {name} w{warps} c{chunk} it={ni}", timeit(f, *kin)))
                    except Exception as e:
                        print(name, "failed", str(e)[:200])
    ref = jax.vmap(lambda *o: R.refine_skeleton(o[0], sk.edges, *o[1:]).x)(*args)
    new = F.refine_skeletons_fused(args[0], sk.edges, *args[1:], interpret=INTERP).x
    print("new fused vs XLA refine, 50 it, max |dx| mm:", 1e3 * float(jnp.max(jnp.abs(new - ref))))
    for n, t in rows: print(f"{n:<45}{t:9.3f} ms")
main()

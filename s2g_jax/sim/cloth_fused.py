"""A whole cloth step (all its XPBD substeps) as one GPU kernel (Pallas, Triton backend).

In XLA a substep is a chain of small programs: each of the distance pass's colours
(25 for the T-shirt) is a gather, a little arithmetic and a full rewrite of every
world's positions, so a substep reads and writes all positions about 80 times, and
at 1024 worlds that memory traffic caps an H100 at about 2e9 vertex-substeps/s
(docs/benchmarks.md, "Simulator"). Here one program per world runs every substep of
`cloth.cloth_step` on its own vertices, which stay in the L1/L2 caches:

1. predict: damped velocity plus gravity, clamped to ``max_speed``; x += h v;
2. pins: the active pinned vertices move to their interpolated targets;
3. the distance constraints, colour by colour (`_solve_colour`), in
   ``model.distance_passes`` passes: within a colour no vertex is in two
   constraints, so the writes by index never collide;
4. the layer pairs pushed apart off the board (each vertex is in at most one pair,
   which `build_cloth` checks, so the pairs' writes never collide either);
5. contact with the board and the table, friction, and v = (x - x_prev) / h;

with a barrier between phases. Each vertex is one 16-byte (x, y, z, inverse mass)
vector, its velocity another (vx, vy, vz, pinned flag); a third buffer holds x_prev.
Scattered stores reach L2 a 32-byte sector at a time: with separate x, y, z and mass
arrays a constraint touched 14 sectors instead of 4, and the distance pass alone ran
at 2.47e9 instead of 4.07e9 vertex-substeps/s (H200, 1024 worlds).

An earlier kernel ran only the distance pass and left the other phases to XLA; it
lost to this one at every world count measured (H100 and H200, docs/benchmarks.md)
and was removed.

Same arithmetic as `cloth.cloth_step`; results differ by rounding only.
``model.replace(distance_pass="fused")`` selects it inside `cloth_step`;
``"fused-interpret"`` runs it in Pallas's interpreter (any backend; slow, for tests).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from s2g_jax import _pallas
from s2g_jax._checks import check_shape
from s2g_jax.sim.cloth import _TOPOLOGY
from s2g_jax.sim.cloth_contact import _box, _edge_rounding, friction_coefficient

#: per-world scalars, one row of `_NS` floats per world (see `_world_scalars`)
_NS = 32
_H, _DECAY, _VMAX, _GH, _ALPHA, _ALPHA_B, _R, _TABLE, _MU = 0, 1, 2, 3, 6, 7, 8, 9, 10
_LO, _HI, _RHO, _GAP, _PUSH, _SIDE = 11, 14, 17, 18, 19, 20
_CHUNK = 256  # vertices (or layer pairs) per vector in the per-vertex phases


def _solve_colour(x_ref, xo, k, mp: int, topo_refs, alpha, alpha_b) -> None:
    """Inside a kernel: the XPBD distance constraints of colour ``k`` on one world's
    vertices in ``x_ref`` from offset ``xo`` (16-byte (x, y, z, inverse mass) vectors).
    ``topo_refs``: the constraint arrays of `_layout_topology` (``mp`` per colour)."""
    i_ref, j_ref, rest_ref, bend_ref = topo_refs
    lane = jnp.arange(4, dtype=jnp.int32)[None, :]
    co = k * mp
    i, j = i_ref[pl.ds(co, mp)], j_ref[pl.ds(co, mp)]
    rest, bend = rest_ref[pl.ds(co, mp)], bend_ref[pl.ds(co, mp)]
    at_i, at_j = xo + i[:, None] * 4 + lane, xo + j[:, None] * 4 + lane
    xi, xj = x_ref[at_i], x_ref[at_j]  # (mp, 4): x, y, z, inverse mass
    wi = jnp.sum(jnp.where(lane == 3, xi, 0.0), axis=1)
    wj = jnp.sum(jnp.where(lane == 3, xj, 0.0), axis=1)
    d = jnp.where(lane < 3, xi - xj, 0.0)
    dist = jnp.sqrt(jnp.sum(d * d, axis=1) + 1e-18)
    a = jnp.where(bend > 0.5, alpha_b, alpha)
    dl = -(dist - rest) / (wi + wj + a + 1e-12)  # padding: rest = dist = 0
    step = dl[:, None] * (d / dist[:, None])  # 0 in the mass lane
    x_ref[at_i] = xi + wi[:, None] * step
    x_ref[at_j] = xj - wj[:, None] * step


def _layout_topology(topo, vp: int):
    """Flat per-colour constraint arrays, padded to a power of 2; padded and
    invalid constraints point both ends at the dump slot ``vp - 1``."""
    idx, rest, bend, valid = topo[0], topo[1], topo[2], topo[3]
    n_c, m = idx.shape[0], idx.shape[1]
    mp = _pallas.next_pow2(m)
    dump = vp - 1

    def pad(a, fill):
        return jnp.pad(a, ((0, 0), (0, mp - m)), constant_values=fill)

    ok = pad(valid, False)
    i = jnp.where(ok, pad(idx[..., 0], 0), dump).astype(jnp.int32).reshape(-1)
    j = jnp.where(ok, pad(idx[..., 1], 0), dump).astype(jnp.int32).reshape(-1)
    r = jnp.where(ok, pad(rest, 0.0), 0.0).astype(jnp.float32).reshape(-1)
    bd = pad(bend, False).astype(jnp.float32).reshape(-1)
    return n_c, mp, (i, j, r, bd)


def _to_vectors(x: jax.Array, fourth: jax.Array, vp: int) -> jax.Array:
    """(B, V, 3) and (B, V) -> the kernels' flat (B * vp * 4,) float32 layout: one
    16-byte vector per vertex, zero-padded to ``vp`` slots."""
    f32 = jnp.float32
    xw = jnp.concatenate([x.astype(f32), fourth.astype(f32)[..., None]], -1)
    return jnp.pad(xw, ((0, 0), (0, vp - x.shape[1]), (0, 0))).reshape(-1)


def _from_vectors(flat: jax.Array, vp: int, n_v: int, dtype) -> jax.Array:
    """Inverse of `_to_vectors` for the first three components: (B, V, 3)."""
    return flat.reshape(-1, vp, 4)[:, :n_v, :3].astype(dtype)


def _kernel(
    n_sub: int, n_col: int, mp: int, vp: int, pp: int, kp: int, interpret: bool, n_pass: int = 1
):
    """One world per program: ``n_sub`` substeps over ``vp`` vertex slots (the last a
    dump for padding), ``n_pass`` passes over ``n_col`` colours of ``mp`` constraints,
    ``pp`` layer pairs and ``kp`` pins (both padded with the dump). ``_CHUNK`` was not
    tuned."""
    barrier = _pallas.barrier(interpret)
    ch = min(_CHUNK, vp)
    cp = min(_CHUNK, pp)

    def kernel(x_in, v_in, s_ref, pin_i, pin_a, pin_b, pin_on, ci, cj, crest, cbend,
               lo_ref, li_ref, x_ref, v_ref, xp_ref):  # fmt: skip
        b = pl.program_id(0)
        xo = b * 4 * vp
        for c in range(4):
            x_ref[pl.ds(xo + c * vp, vp)] = x_in[pl.ds(xo + c * vp, vp)]
            v_ref[pl.ds(xo + c * vp, vp)] = v_in[pl.ds(xo + c * vp, vp)]

        def s(k):  # this world's k-th scalar
            return s_ref[b * _NS + k]

        h, decay, vmax, r = s(_H), s(_DECAY), s(_VMAX), s(_R)
        gh = [s(_GH + c) for c in range(3)]
        lo, hi = [s(_LO + c) for c in range(3)], [s(_HI + c) for c in range(3)]
        lane = jnp.arange(4, dtype=jnp.int32)[None, :]

        def comps(ref, at):  # the 4 components of the vertices at offsets ``at``
            return [ref[at + c] for c in range(4)]

        def predict(k, carry):
            at = xo + 4 * (k * ch + jnp.arange(ch, dtype=jnp.int32))
            x, v = comps(x_ref, at), comps(v_ref, at)
            free = v[3] < 0.5
            v = [jnp.where(free, (v[c] + gh[c]) * decay, 0.0) for c in range(3)]
            speed = jnp.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
            scale = jnp.minimum(1.0, vmax / jnp.maximum(speed, 1e-12))
            for c in range(3):
                xp_ref[at + c] = x[c]
                x_ref[at + c] = x[c] + h * (v[c] * scale)
                v_ref[at + c] = v[c] * scale
            return carry

        def colour(k, carry):
            barrier()  # the previous phase's writes visible to every thread
            _solve_colour(x_ref, xo, k, mp, (ci, cj, crest, cbend), s(_ALPHA), s(_ALPHA_B))
            return carry

        def layers(k, carry):
            sl = pl.ds(k * cp, cp)
            ao, ai = xo + 4 * lo_ref[sl], xo + 4 * li_ref[sl]
            xo_, xi_ = comps(x_ref, ao), comps(x_ref, ai)
            mid = [0.5 * (xo_[c] + xi_[c]) for c in range(3)]
            away = [mid[c] - jnp.clip(mid[c], lo[c], hi[c]) for c in range(3)]
            dist = jnp.sqrt(away[0] * away[0] + away[1] * away[1] + away[2] * away[2])
            n = [a / jnp.maximum(dist, 1e-9) for a in away]
            gap = sum((xo_[c] - xi_[c]) * n[c] for c in range(3)) - s(_GAP)
            wsum = xo_[3] + xi_[3]
            push = jnp.minimum(-gap, s(_PUSH))
            on = (dist > r) & (gap < 0) & (wsum > 0)
            corr = jnp.where(on, push / jnp.maximum(wsum, 1e-12), 0.0)
            for c in range(3):
                x_ref[ao + c] = xo_[c] + xo_[3] * corr * n[c]
                x_ref[ai + c] = xi_[c] - xi_[3] * corr * n[c]
            return carry

        def contact(k, carry):
            at = xo + 4 * (k * ch + jnp.arange(ch, dtype=jnp.int32))
            x, xp = comps(x_ref, at), comps(xp_ref, at)
            # the board's signed distance and normal at x_prev (`cloth.board_distance`)
            cen = [0.5 * (lo[c] + hi[c]) for c in range(3)]
            half = [0.5 * (hi[c] - lo[c]) for c in range(3)]
            rho = s(_RHO)
            rel = [xp[c] - cen[c] for c in range(3)]
            sgn = [jnp.where(rel[c] >= 0, 1.0, -1.0) for c in range(3)]
            d = [jnp.abs(rel[c]) - (half[c] - rho) for c in range(3)]
            out = [jnp.maximum(dc, 0.0) for dc in d]
            out_len = jnp.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
            deepest = jnp.maximum(jnp.maximum(d[0], d[1]), d[2])
            sdf = out_len + jnp.minimum(deepest, 0.0) - rho
            k0 = (d[0] >= d[1]) & (d[0] >= d[2])
            k1 = ~k0 & (d[1] >= d[2])
            axis = [k0, k1, ~(k0 | k1)]
            outside = out_len > 1e-9
            n = [jnp.where(outside, sgn[c] * out[c] / jnp.maximum(out_len, 1e-12),
                           jnp.where(axis[c], sgn[c], 0.0)) for c in range(3)]  # fmt: skip
            cpt = [xp[c] - sdf * n[c] for c in range(3)]
            d_box = jnp.maximum(r - sum((x[c] - cpt[c]) * n[c] for c in range(3)), 0.0)
            d_tab = jnp.maximum(s(_TABLE) + r - x[2], 0.0)
            table = d_tab > d_box
            n = [jnp.where(table, 0.0, n[0]), jnp.where(table, 0.0, n[1]),
                 jnp.where(table, 1.0, n[2])]  # fmt: skip
            dd = jnp.where(x[3] > 0, jnp.maximum(d_box, d_tab), 0.0)
            x = [x[c] + dd * n[c] for c in range(3)]
            dp = [x[c] - xp[c] for c in range(3)]
            dn = sum(dp[c] * n[c] for c in range(3))
            tang = [dp[c] - dn * n[c] for c in range(3)]
            tl = jnp.sqrt(tang[0] * tang[0] + tang[1] * tang[1] + tang[2] * tang[2])
            mu_d = friction_coefficient(s(_MU), s(_SIDE), n[2]) * dd
            scale = jnp.where(tl <= mu_d, 1.0, mu_d / jnp.maximum(tl, 1e-12))
            for c in range(3):
                xc = x[c] - jnp.where(dd > 0, scale * tang[c], 0.0)
                x_ref[at + c] = xc
                v_ref[at + c] = (xc - xp[c]) / h
            return carry

        def substep(t, carry):
            barrier()
            jax.lax.fori_loop(0, vp // ch, predict, 0)
            barrier()
            # pins: the active ones move to their targets' interpolation at this substep
            frac = (t + 1.0) / n_sub
            at = xo + pin_i[pl.ds(b * kp, kp)][:, None] * 4 + lane
            rows = b * kp * 4 + jnp.arange(kp, dtype=jnp.int32)[:, None] * 4 + lane
            pa, pb = pin_a[rows], pin_b[rows]  # (kp, 4): start and target, 0 in lane 3
            on = (pin_on[pl.ds(b * kp, kp)] > 0.5)[:, None] & (lane < 3)
            x_ref[at] = jnp.where(on, pa + frac * (pb - pa), x_ref[at])
            for _ in range(n_pass):  # a few passes at most: unrolled
                jax.lax.fori_loop(0, n_col, colour, 0)
            barrier()
            jax.lax.fori_loop(0, pp // cp, layers, 0)
            barrier()
            jax.lax.fori_loop(0, vp // ch, contact, 0)
            return carry

        jax.lax.fori_loop(0, n_sub, substep, 0)

    return kernel


def _world_scalars(params, dt, n_sub: int, n_b: int) -> jax.Array:
    """(B, `_NS`) float32: the per-world constants of a step (see the index names)."""
    f32 = jnp.float32

    def col(a, n=1):  # a per-world or shared value as (B, n)
        return jnp.broadcast_to(jnp.asarray(a, f32).reshape(-1, n), (n_b, n))

    h = col(dt) / n_sub
    lo, hi = jax.vmap(_box)(jax.tree.map(lambda a: col(a)[:, 0], params.platen))  # (B, 3)
    rho = _edge_rounding(col(params.edge_radius)[:, 0], lo, hi)[:, None]
    out = jnp.concatenate(
        [
            h,
            jnp.exp(-col(params.damping) * h),
            col(params.max_speed),
            col(params.gravity, 3) * h,
            col(params.stretch_compliance) / (h * h),
            col(params.bend_compliance) / (h * h),
            col(params.thickness),
            col(params.table_z),
            col(params.friction),
            lo,
            hi,
            rho,
            col(params.layer_gap),
            col(params.layer_push_speed) * h,
            col(params.side_friction_scale),
        ],
        axis=1,
    )
    return jnp.pad(out, ((0, 0), (0, _NS - out.shape[1])))


@functools.partial(jax.jit, static_argnames=("num_substeps", "interpret", "num_warps"))
def fused_cloth_step(
    model,
    params,
    x: jax.Array,
    v: jax.Array,
    pins,
    dt: jax.Array,
    num_substeps: int = 8,
    interpret: bool = False,
    num_warps: int = 4,
) -> tuple[jax.Array, jax.Array]:
    """`cloth.cloth_step` for B worlds sharing one `ClothModel`, as one kernel.

    Args:
        model: the shared `ClothModel`.
        params: `ClothParams` whose leaves are per world (leading axis B) or shared.
        x, v: (B, V, 3) float32 positions (m) and velocities (m/s).
        pins: `Pins` with index (B, K), target (B, K, 3), active (B, K).
        dt: (B,) or () step length (s).
        num_substeps: static, XPBD substeps per step.
        interpret: run in Pallas's interpreter (any backend) instead of Triton.
        num_warps: static, warps per world's program.

    Returns:
        (B, V, 3) positions and velocities after the step.

    Example:
        >>> x, v = fused_cloth_step(model, params, x, v, pins, dt)  # doctest: +SKIP
    """
    sizes = check_shape("x", x, ("B", "V", 3))
    n_b, n_v = sizes["B"], sizes["V"]
    if n_v != model.num_vertices:
        raise ValueError(f"x: {n_v} vertices, the model has {model.num_vertices}")
    check_shape("v", v, (n_b, n_v, 3))
    k = check_shape("pins.index", pins.index, (n_b, "K"))["K"]
    check_shape("pins.target", pins.target, (n_b, k, 3))
    check_shape("pins.active", pins.active, (n_b, k))
    f32 = jnp.float32
    vp = _pallas.next_pow2(n_v + 1)  # at least one spare slot: the dump
    dump = vp - 1
    topo = tuple(getattr(model, name) for name in _TOPOLOGY)
    n_col, mp, (ci, cj, crest, cbend) = _layout_topology(topo, vp)

    # what `cloth_step` works out once per step: pinned vertices weigh nothing
    rows = jnp.arange(n_b)[:, None]
    pinned = jnp.zeros((n_b, n_v), bool).at[rows, pins.index].max(pins.active)
    w = jnp.where(pinned, 0.0, model.inv_mass[None].astype(f32))
    xw, vw = _to_vectors(x, w, vp), _to_vectors(v, pinned, vp)

    kp = _pallas.next_pow2(k)
    pad_k = ((0, 0), (0, kp - k))
    pin_i = jnp.pad(pins.index.astype(jnp.int32), pad_k, constant_values=dump)
    pin_on = jnp.pad(pins.active.astype(f32), pad_k)
    start = jnp.take_along_axis(x.astype(f32), pins.index[..., None].astype(jnp.int32), 1)
    pin_a, pin_b = (
        jnp.pad(jnp.pad(a.astype(f32), ((0, 0), (0, 0), (0, 1))), (*pad_k, (0, 0)))
        for a in (start, pins.target)
    )

    lp = model.layer_pairs.astype(jnp.int32)
    pp = _pallas.next_pow2(lp.shape[0])
    lo_i, li_i = (jnp.pad(lp[:, c], (0, pp - lp.shape[0]), constant_values=dump) for c in (0, 1))

    scal = _world_scalars(params, dt, num_substeps, n_b)
    out = jax.ShapeDtypeStruct((n_b * vp * 4,), f32)
    xs, vs, _ = pl.pallas_call(
        _kernel(num_substeps, n_col, mp, vp, pp, kp, interpret, model.distance_passes),
        out_shape=(out, out, out),
        grid=(n_b,),
        name="s2g_cloth_step",
        **_pallas.call_kwargs(interpret, num_warps),
    )(xw, vw, scal.reshape(-1), pin_i.reshape(-1), pin_a.reshape(-1),
      pin_b.reshape(-1), pin_on.reshape(-1), ci, cj, crest, cbend, lo_i, li_i)  # fmt: skip
    return _from_vectors(xs, vp, n_v, x.dtype), _from_vectors(vs, vp, n_v, v.dtype)

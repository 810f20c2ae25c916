"""The cloth's Gauss-Seidel distance pass as one GPU kernel (Pallas, Triton backend).

In XLA each of the pass's colours (25 for the T-shirt) is a gather, a little
arithmetic and a full rewrite of every world's positions, so one substep reads and
writes all positions about 80 times: at 1024 worlds that is the memory traffic that
caps the H100 at about 2e9 vertex-substeps/s (docs/benchmarks.md, "Simulator"). Here
one program per world runs every colour: it copies the world's positions once, then
for each colour gathers the two ends of its constraints, and writes the two moved
ends back by index (within a colour no vertex belongs to two constraints, so the
writes never collide), with a barrier between colours. Positions stay in the L1/L2
caches instead of making round trips to HBM. Each vertex is one 16-byte vector
(x, y, z, inverse mass): scattered stores reach L2 a 32-byte sector at a time, and
with separate x, y, z and mass arrays a constraint touched 14 sectors instead of 4
(on an H200 that layout ran at 2.47e9 vertex-substeps/s at 1024 worlds, this one at
4.07e9; docs/benchmarks.md).

Same arithmetic as `cloth._distance_pass` (XPBD with the multiplier reset every
substep); the results differ only in rounding. `fused_distance_pass` is the batched
function; `cloth.ClothModel.distance_pass` selects it inside `cloth_step`.
``interpret=True`` runs the kernel through Pallas's interpreter (any backend; slow,
for tests).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from s2g_jax import _pallas
from s2g_jax._checks import check_shape


def solve_colour(x_ref, xo, k, mp: int, topo_refs, alpha, alpha_b) -> None:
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


def _kernel(num_colours: int, mp: int, vp: int, interpret: bool):
    """One world per program. A world's vertices are ``vp`` slots (a power of 2 above
    V; the last is a dump that padded constraints write to) of 16 bytes each: x, y, z
    and the inverse mass side by side, so a constraint end is one vector load and one
    vector store. Constraints lie per colour in blocks of ``mp``."""
    barrier = _pallas.barrier(interpret)

    def kernel(x_in, a_ref, ab_ref, i_ref, j_ref, rest_ref, bend_ref, x_ref):
        b = pl.program_id(0)
        xo = b * 4 * vp
        for c in range(4):
            x_ref[pl.ds(xo + c * vp, vp)] = x_in[pl.ds(xo + c * vp, vp)]
        alpha, alpha_b = a_ref[b], ab_ref[b]
        topo_refs = (i_ref, j_ref, rest_ref, bend_ref)

        def colour(k, carry):
            barrier()  # the previous colour's writes visible to every thread
            solve_colour(x_ref, xo, k, mp, topo_refs, alpha, alpha_b)
            return carry

        jax.lax.fori_loop(0, num_colours, colour, 0)

    return kernel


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


@functools.partial(jax.jit, static_argnames=("interpret", "num_warps"))
def fused_distance_pass(
    topo: tuple,
    x: jax.Array,
    w: jax.Array,
    alpha: jax.Array,
    alpha_b: jax.Array,
    interpret: bool = False,
    num_warps: int = 4,
) -> jax.Array:
    """One Gauss-Seidel pass over the colours for B worlds, as one kernel.

    Args:
        topo: the `cloth._TOPOLOGY` arrays of a `ClothModel` (shared by the worlds).
        x: (B, V, 3) float32 positions (m); w: (B, V) inverse masses (0: pinned).
        alpha, alpha_b: (B,) stretch and bending compliance over h^2.
        interpret: run in Pallas's interpreter (any backend) instead of Triton.
        num_warps: static, warps per world's program.

    Returns:
        (B, V, 3) positions after the pass.

    Example:
        >>> x = fused_distance_pass(topo, x, w, alpha, alpha_b)  # doctest: +SKIP
    """
    sizes = check_shape("x", x, ("B", "V", 3))
    n_b, n_v = sizes["B"], sizes["V"]
    check_shape("w", w, (n_b, n_v))
    check_shape("alpha", alpha, (n_b,))
    check_shape("alpha_b", alpha_b, (n_b,))
    if topo[0].ndim != 3 or topo[0].shape[-1] != 2:
        raise ValueError(f"topo: constraint pairs (C, M, 2) expected, got {topo[0].shape}")
    vp = _pallas.next_pow2(n_v + 1)  # at least one spare slot: the dump
    n_c, mp, (i, j, rest, bend) = _layout_topology(topo, vp)
    f32 = jnp.float32
    out = pl.pallas_call(
        _kernel(n_c, mp, vp, interpret),
        out_shape=jax.ShapeDtypeStruct((n_b * vp * 4,), f32),
        grid=(n_b,),
        **_pallas.call_kwargs(interpret, num_warps),
    )(to_vectors(x, w, vp), alpha.astype(f32), alpha_b.astype(f32), i, j, rest, bend)
    return from_vectors(out, vp, n_v, x.dtype)


def to_vectors(x: jax.Array, fourth: jax.Array, vp: int) -> jax.Array:
    """(B, V, 3) and (B, V) -> the kernels' flat (B * vp * 4,) float32 layout: one
    16-byte vector per vertex, zero-padded to ``vp`` slots."""
    f32 = jnp.float32
    xw = jnp.concatenate([x.astype(f32), fourth.astype(f32)[..., None]], -1)
    return jnp.pad(xw, ((0, 0), (0, vp - x.shape[1]), (0, 0))).reshape(-1)


def from_vectors(flat: jax.Array, vp: int, n_v: int, dtype) -> jax.Array:
    """Inverse of `to_vectors` for the first three components: (B, V, 3)."""
    return flat.reshape(-1, vp, 4)[:, :n_v, :3].astype(dtype)

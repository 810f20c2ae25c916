"""Contact of the XPBD cloth (`s2g_jax.sim.cloth`) with the platen and the table.

The board is a box with rounded edges (`board_distance`: signed distance and outward
normal). A vertex closer than the cloth's thickness is pushed out along the normal
of the board's tangent plane at its substep start, and its tangential motion over
the substep is cut by position-based Coulomb friction (`contact_friction`: one
coefficient on the top and the table, a share of it on the board's ends and sides).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from s2g_jax._xyz import dot3, max3
from s2g_jax.geometry.platen import Platen

if TYPE_CHECKING:
    from s2g_jax.sim.cloth import ClothParams


def _box(platen: Platen) -> tuple[jax.Array, jax.Array]:
    """(3,) lower and upper corners of the board (top at z = 0)."""
    hx, hy = jnp.asarray(platen.length) / 2, jnp.asarray(platen.width) / 2
    th = jnp.asarray(platen.thickness)
    zero = jnp.zeros_like(hx)
    return jnp.stack([-hx, -hy, -th]), jnp.stack([hx, hy, zero])


def _edge_rounding(edge_radius, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """The board's edge radius, kept below 0.9 of its smallest half-extent."""
    return jnp.minimum(jnp.asarray(edge_radius), 0.9 * jnp.min(0.5 * (hi - lo), axis=-1))


def board_distance(params: ClothParams, p: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Signed distance (N,) to the board, a box with edges rounded by edge_radius,
    and the outward unit normal (N, 3) of its nearest surface point."""
    lo, hi = _box(params.platen)
    c, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    rho = _edge_rounding(params.edge_radius, lo, hi)
    rel = p - c
    sgn = jnp.where(rel >= 0, 1.0, -1.0)
    d = jnp.abs(rel) - (half - rho)
    out = jnp.maximum(d, 0.0)
    out_len = jnp.sqrt(dot3(out, out))
    d0, d1, d2 = d[..., 0], d[..., 1], d[..., 2]
    deepest = max3(d)
    sdf = out_len + jnp.minimum(deepest, 0.0) - rho
    n_out = sgn * out / jnp.maximum(out_len, 1e-12)[:, None]
    # one-hot of the first deepest axis (as argmax), written out like `dot3`
    k0 = (d0 >= d1) & (d0 >= d2)
    k1 = ~k0 & (d1 >= d2)
    n_in = sgn * jnp.stack([k0, k1, ~(k0 | k1)], -1).astype(p.dtype)
    return sdf, jnp.where((out_len > 1e-9)[:, None], n_out, n_in)


def _collide(params: ClothParams, x, x_prev, w):
    """Push vertices to at least ``thickness`` from the board and the table, with friction.

    The contact plane is the board's tangent plane at the point nearest to where the
    vertex was at the start of the substep, so a fast vertex cannot tunnel through
    the thin board to its far side.
    """
    r = jnp.asarray(params.thickness)
    sdf_p, n = board_distance(params, x_prev)
    cp = x_prev - sdf_p[:, None] * n  # nearest board point; from inside, the nearest face
    d_box = jnp.maximum(r - dot3(x - cp, n), 0.0)
    d_tab = jnp.maximum(jnp.asarray(params.table_z) + r - x[:, 2], 0.0)
    n = jnp.where((d_tab > d_box)[:, None], jnp.array([0.0, 0.0, 1.0]), n)
    d = jnp.maximum(d_box, d_tab) * (w > 0)
    x = x + d[:, None] * n
    # Position-based Coulomb friction on this substep's tangential motion.
    dp = x - x_prev
    tang = dp - dot3(dp, n)[..., None] * n
    tl = jnp.sqrt(dot3(tang, tang))
    mu_d = contact_friction(params, n[..., 2]) * d
    scale = jnp.where(tl <= mu_d, 1.0, mu_d / jnp.maximum(tl, 1e-12))
    return x - jnp.where((d > 0)[:, None], scale[:, None] * tang, 0.0)


def contact_friction(params: ClothParams, normal_z: jax.Array) -> jax.Array:
    """Coulomb coefficient of a contact whose unit normal has z component
    ``normal_z`` (any shape): ``friction`` on the board's top and the table (z = 1),
    ``friction * side_friction_scale`` on vertical faces, blended in between."""
    return friction_coefficient(params.friction, params.side_friction_scale, normal_z)


def friction_coefficient(mu, side_scale, normal_z: jax.Array) -> jax.Array:
    """`contact_friction` from its two coefficients (also used inside `cloth_fused`'s
    kernel)."""
    top = jnp.clip(normal_z, 0.0, 1.0)
    return jnp.asarray(mu) * (top + (1.0 - top) * jnp.asarray(side_scale))

"""The screen-printing platen, and the unfolding of garment points onto its top plane.

World frame: origin at the centre of the platen's top surface, x along the long side,
y along the short side, z up. The top surface is the rectangle |x| <= L/2, |y| <= W/2
at z = 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from s2g_jax import _struct as struct
from s2g_jax._checks import check_shape


@struct.dataclass
class Platen:
    """Platen board dimensions in metres (traced, so a sweep over sizes does not recompile).

    Attributes:
        length: () float, extent along x (the paper's board: 0.58 m).
        width: () float, extent along y (0.28 m).
        thickness: () float, board thickness; the underside is at z = -thickness.
    """

    length: jax.Array | float = 0.58
    width: jax.Array | float = 0.28
    thickness: jax.Array | float = 0.02


def unfold_to_platen(points: jax.Array, platen: Platen, top_tol: float = 1e-3) -> jax.Array:
    """Map 3D garment points onto the platen's top plane (2D, metres).

    A point over the board (inside the top rectangle) and above the board's mid-plane
    is projected straight down, as is any point at or above the top surface
    (z >= -top_tol). A point hanging past an edge below the top is rotated into the
    plane about the edge line it lies farthest beyond, to the outside of that edge:
    its distance to the line and its coordinate along it are kept, so cloth hanging
    over an edge is laid back out flat. A point under the board (inside the rectangle, below its
    mid-plane: the back panel) is also rotated about its nearest edge, which maps it
    outside the board; such points are not meant for planar registration.

    Args:
        points: (N, 3) float, world coordinates.
        platen: board dimensions.
        top_tol: () float, how far below z = 0 still counts as lying on the top (m).

    Returns:
        (N, 2) float, unfolded xy coordinates.

    Example:
        >>> unfold_to_platen(jnp.array([[0.0, 0.14, -0.1]]), Platen())  # hangs 10 cm
        Array([[0.  , 0.24]], dtype=float32)
    """
    check_shape("points", points, (None, 3))
    hx = jnp.asarray(platen.length) / 2
    hy = jnp.asarray(platen.width) / 2
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    depth = jnp.maximum(-z, 0.0)
    # Offset beyond each of the four edge lines (negative = inside the footprint):
    # y = +hy, y = -hy, x = +hx, x = -hx. The point hangs from the edge it lies
    # farthest beyond; its distance to that edge line is the unfolding radius and
    # its coordinate along the edge is kept.
    off = jnp.stack([y - hy, -y - hy, x - hx, -x - hx], axis=-1)  # (N, 4)
    nearest = jnp.argmax(off, axis=-1)
    o = jnp.take_along_axis(off, nearest[:, None], -1)[:, 0]
    r = jnp.sqrt(o**2 + depth**2)
    unf_x = jnp.stack([x, x, hx + r, -hx - r], axis=-1)
    unf_y = jnp.stack([hy + r, -hy - r, y, y], axis=-1)
    ux = jnp.take_along_axis(unf_x, nearest[:, None], -1)[:, 0]
    uy = jnp.take_along_axis(unf_y, nearest[:, None], -1)[:, 0]
    # Rotate what hangs past an edge below the top, and what lies under the board
    # (below its mid-plane); project everything else (on or above the board, or a
    # few millimetres of estimation noise below its top surface).
    hanging = (o > 0) & (z < -top_tol)
    under = (o <= 0) & (z < -0.5 * jnp.asarray(platen.thickness))
    flat = ~(hanging | under)
    return jnp.stack([jnp.where(flat, x, ux), jnp.where(flat, y, uy)], axis=-1)


def wrap_onto_platen(
    flat: jax.Array, on_back: jax.Array, platen: Platen, layer_gap: float = 0.005
) -> jax.Array:
    """Lay a flat garment layout onto the platen (the inverse of `unfold_to_platen`).

    The flat layout has the garment centred on the board. Front-layer points over the
    board stay on the top surface; those beyond an edge hang straight down from the
    edge they overhang most (by their distance past it), ``layer_gap`` outside the
    board. Back-layer
    points over the board lie under it (z = -thickness); beyond an edge they hang
    down on the board's side, meeting the front layer at the bottom of the fold.

    Args:
        flat: (N, 2) float, flat-layout xy (m).
        on_back: (N,) bool, True for points on the back layer.
        platen: board dimensions.
        layer_gap: () float, outward offset of hanging front-layer points (m).

    Returns:
        (N, 3) float, world coordinates.

    Example:
        >>> wrap_onto_platen(jnp.array([[0.0, 0.24]]), jnp.array([False]), Platen())
        Array([[ 0.   ,  0.145, -0.1  ]], dtype=float32)
    """
    check_shape("flat", flat, ("N", 2))
    check_shape("on_back", on_back, ("N",))
    hx = jnp.asarray(platen.length) / 2
    hy = jnp.asarray(platen.width) / 2
    x, y = flat[:, 0], flat[:, 1]
    over_x = jnp.maximum(jnp.abs(x) - hx, 0.0)
    over_y = jnp.maximum(jnp.abs(y) - hy, 0.0)
    use_y = over_y >= over_x
    depth = jnp.maximum(over_x, over_y)
    gap = jnp.where(on_back, 0.0, layer_gap) * (depth > 0)
    # Hang from the edge it overhangs most; a point past a corner hangs at the corner
    # (so unfolding recovers only its larger overhang).
    wx = jnp.clip(x, -hx, hx) + jnp.where(use_y, 0.0, jnp.sign(x) * gap)
    wy = jnp.clip(y, -hy, hy) + jnp.where(use_y, jnp.sign(y) * gap, 0.0)
    top = jnp.where(on_back, -jnp.asarray(platen.thickness), 0.0)
    wz = jnp.minimum(top, -depth)
    return jnp.stack([wx, wy, wz], axis=-1)
